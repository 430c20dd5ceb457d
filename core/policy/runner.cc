#include "core/policy/runner.h"
#include "core/common/clock.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/data/video_writer.h"
#include "core/sim/env.h"

namespace flare::policy {
namespace {
using ::flare::NowS;
}  // namespace

PolicyRunner::PolicyRunner(Policy* policy, std::string adapter_id, std::string instruction, int exec_steps)
    : policy_(policy), adapter_id_(std::move(adapter_id)), instruction_(std::move(instruction)) {
  const int k = policy_->config().chunk;
  exec_steps_ = exec_steps <= 0 ? k : std::min(exec_steps, k);
}

absl::StatusOr<sim::Action> PolicyRunner::Act(const sim::Observation& obs) {
  if (ensemble_m_ >= 0) queue_.clear();  // every step infers
  if (queue_.empty()) {
    InferRequest r;
    r.adapter_id = adapter_id_;
    r.low_dim = obs.low_dim;
    if (policy_->config().obs_mode == "rgb") r.images = obs.images;
    r.instruction = instruction_;
    const double t0 = NowS();
    auto res = policy_->Infer(r);
    latencies_s_.push_back(NowS() - t0);
    if (!res.ok()) return res.status();
    ++inferences_;
    if (ensemble_m_ >= 0) {
      const int64_t k = static_cast<int64_t>(res->chunk.size());
      live_.emplace_back(step_, std::move(res->chunk));
      while (!live_.empty() && step_ - live_.front().first >= k) live_.pop_front();
      sim::Action mean{};
      double total = 0;
      int i = 0;
      for (const auto& [at, chunk] : live_) {
        const double w = std::exp(-ensemble_m_ * i++);
        for (int d = 0; d < 7; ++d) mean[d] += w * chunk[step_ - at][d];
        total += w;
      }
      for (double& v : mean) v /= total;
      ++step_;
      return mean;
    }
    for (int i = 0; i < exec_steps_; ++i) queue_.push_back(res->chunk[i]);
  }
  sim::Action a = queue_.front();
  queue_.pop_front();
  return a;
}

void PolicyRunner::SetAdapter(const std::string& adapter_id, const std::string& instruction) {
  adapter_id_ = adapter_id;
  instruction_ = instruction;
  queue_.clear();
  live_.clear();  // another skill's chunks are not this one's
}

void PolicyRunner::Reset() {
  queue_.clear();
  live_.clear();
  step_ = 0;
}

absl::StatusOr<RolloutReport> RunRollouts(Policy* policy, const sim::TaskSpec& spec, const RolloutOptions& o) {
  if (o.n < 1) return absl::InvalidArgumentError("n must be at least 1");
  if (absl::Status s = sim::ValidateStallKick(o.stall_kick); !s.ok()) return s;
  for (const auto& [fault_step, fault] : o.faults) {
    if (fault_step < 0) return absl::InvalidArgumentError(absl::StrCat("fault step ", fault_step, " is negative"));
  }
  std::string instruction;
  if (o.adapter_id != kBaseAdapterId) {
    auto info = policy->GetAdapter(o.adapter_id);
    if (!info.ok()) return info.status();
    if (info->instruction.empty()) instruction = spec.instruction;
  } else {
    instruction = spec.instruction;
  }
  if (!o.video_dir.empty()) std::filesystem::create_directories(o.video_dir);
  if (!o.trace_dir.empty()) std::filesystem::create_directories(o.trace_dir);
  RolloutReport report;
  report.trials = o.n;
  report.episodes.resize(o.n);
  std::atomic<int> next{0}, done{0}, successes{0};
  std::mutex mu;
  absl::Status first_error;
  const double t0 = NowS();
  auto worker = [&]() {
    // An rgb model sees the cameras at its own size every step.
    const bool rgb = policy->config().obs_mode == "rgb";
    sim::EnvOptions env_options;
    if (rgb) env_options.image_width_px = env_options.image_height_px = policy->config().image_size;
    auto env = sim::Env::Create(spec, env_options);
    if (!env.ok()) {
      std::lock_guard<std::mutex> l(mu);
      first_error = env.status();
      return;
    }
    while (true) {
      const int i = next++;
      if (i >= o.n) return;
      const uint64_t seed = o.seed0 + i;
      absl::Status st = (*env)->Reset(seed);
      if (st.ok() && !o.start_states.empty()) st = (*env)->SetFlatState(o.start_states[i % o.start_states.size()]);
      if (st.ok() && !o.start_states.empty() && o.home_arm) st = (*env)->HomeArm(seed);
      if (st.ok() && !o.start_states.empty() && o.settle_start) st = sim::SettleWithArmHeld(**env).status();
      PolicyRunner runner(policy, o.adapter_id, instruction, o.exec_steps);
      runner.SetTemporalEnsemble(o.ensemble_m);
      std::unique_ptr<data::VideoWriter> video;
      const bool record = !o.video_dir.empty() && i < o.video_count;
      EpisodeOutcome out;
      out.seed = seed;
      std::ofstream trace;
      if (!o.trace_dir.empty() && i < o.trace_count) {
        trace.open(absl::StrFormat("%s/%s_%s_seed%llu.csv", o.trace_dir, spec.id, o.adapter_id, (unsigned long long)seed));
      }
      std::vector<bool> injected(o.faults.size(), false);
      for (int t = 0; st.ok() && t < spec.horizon_steps; ++t) {
        for (size_t k = 0; k < o.faults.size(); ++k) {
          const auto& [fault_step, fault] = o.faults[k];
          // A stall kick advances t several steps at once: a fault scheduled inside it fires now.
          if (fault_step > t || injected[k] || !st.ok()) continue;
          injected[k] = true;
          st = (*env)->InjectFault(sim::FaultForEpisode(fault, seed));
        }
        if (!st.ok()) break;
        sim::Observation obs = (*env)->Observe(record || rgb);
        if (record) {
          auto tile = data::TileSideBySide(obs.images.at("agentview_image"), obs.images.at("robot0_eye_in_hand_image"));
          if (!tile.ok()) { st = tile.status(); break; }
          if (!video) {
            auto v = data::VideoWriter::Create(
                absl::StrFormat("%s/%s_%s_seed%llu.mp4", o.video_dir, spec.id, o.adapter_id, (unsigned long long)seed),
                tile->width_px, tile->height_px, 20.0);
            if (!v.ok()) { st = v.status(); break; }
            video = std::move(*v);
          }
          st = video->AddFrame(*tile, {spec.id, absl::StrCat("adapter ", o.adapter_id), absl::StrCat("step ", t)});
          if (!st.ok()) break;
        }
        if (sim::StallKickDue(o.stall_kick, obs, out.stall_kicks)) {
          const Pose X_WT = sim::StallKickTarget((*env)->EefPose_W(), o.stall_kick.distance_m, seed, out.stall_kicks);
          ++out.stall_kicks;
          for (int s = 0; s < o.stall_kick.max_steps && t < spec.horizon_steps; ++s) {
            std::optional<sim::Action> a = sim::StallKickAction(o.stall_kick, (*env)->EefPose_W(), X_WT);
            if (!a) break;
            auto r = (*env)->Step(*a);
            if (!r.ok()) { st = r.status(); break; }
            ++t;
            if (r->success) { out.success = true; break; }
          }
          runner.Reset();  // plan afresh from where the kick left the hand
          if (!st.ok() || out.success || t >= spec.horizon_steps) { out.steps = t; break; }
          obs = (*env)->Observe(record || rgb);
        }
        auto a = runner.Act(obs);
        if (!a.ok()) { st = a.status(); break; }
        if (trace.is_open()) {
          if (t == 0) {
            trace << "step";
            for (const auto& [key, v] : obs.low_dim) {
              for (size_t k = 0; k < v.size(); ++k) trace << ',' << key << '_' << k;
            }
            for (int k = 0; k < 7; ++k) trace << ",action_" << k;
            trace << '\n';
          }
          trace << t;
          for (const auto& [key, v] : obs.low_dim) {
            for (double x : v) trace << ',' << x;
          }
          for (double x : *a) trace << ',' << x;
          trace << '\n';
        }
        auto r = (*env)->Step(*a);
        if (!r.ok()) { st = r.status(); break; }
        out.steps = t + 1;
        if (r->success) {
          out.success = true;
          break;
        }
      }
      if (video && st.ok()) st = video->Close();
      std::lock_guard<std::mutex> l(mu);
      if (!st.ok() && first_error.ok()) first_error = st;
      report.episodes[i] = out;
      report.inference_latencies_s.insert(report.inference_latencies_s.end(), runner.inference_latencies_s().begin(),
                                          runner.inference_latencies_s().end());
      if (out.success) ++successes;
      ++done;
      if (o.on_episode) o.on_episode(done, successes);
    }
  };
  std::vector<std::thread> threads;
  for (int w = 0; w < std::max(1, o.workers); ++w) threads.emplace_back(worker);
  for (auto& t : threads) t.join();
  if (!first_error.ok()) return first_error;
  report.successes = successes;
  report.wilson95 = WilsonInterval(report.successes, report.trials);
  report.seconds = NowS() - t0;
  return report;
}

}  // namespace flare::policy
