// `flare mine`: stages 1 and 2 of the reset pipeline. The retry-capable task adapter runs for N
// episodes in-process (one shared Policy, one Env per worker); every episode, success or failure,
// is kept with its simulator states, observations and actions in <out>/rollouts.hdf5; every
// failure goes through an arbiter backend (the oracle by default): every analysis is written to
// <out>/analyses.jsonl, and the reset ones to <out>/failures.jsonl, the mined-failures file that
// `flare reset-assets --from` reads (core/reset/mining.h). <out>/summary.json counts outcomes, strategies and reset objects.
// With --fault (the list `flare eval --fault` takes) every episode gets those faults at those steps,
// so the failures mined are the ones the faults cause (a pod dropped near the holder, say).
// With --episodes, every failure is also written as an arbiter episode file (frames as JPEG, the
// privileged snapshot of each frame) under <out>/episodes/, with <out>/labels_<backend>.jsonl
// holding the backend's analyses in the labels format `flare arbiter-eval` reads (with the oracle,
// the labels from the OOD predicates; `flare label-sheet` makes them PNGs for hand labels).
#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "cli/arbiter_flags.h"
#include "cli/cli.h"
#include "core/augment/source.h"
#include "core/arbiter/arbiter.h"
#include "core/arbiter/backends.h"
#include "core/arbiter/episode_io.h"
#include "core/arbiter/oracle.h"
#include "core/common/clock.h"
#include "core/common/stats.h"
#include "core/data/hdf5_writer.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/reset/mining.h"
#include "core/sim/env.h"
#include "core/sim/task_spec.h"
#include "nlohmann/json.hpp"

namespace flare::cli {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

struct MinedEpisode {
  uint64_t seed = 0;
  data::EpisodeRecord record;
  arbiter::Episode frames;  // what the analyst sees
  bool success = false;
};

// One policy episode, recorded the way `flare demos` records an expert's; each fault is injected
// just before its step's observation, with the episode's own draw (as `flare eval --fault`).
absl::Status RunOne(policy::Policy* policy, sim::Env& env, const std::string& adapter, const std::string& instruction,
                    int exec_steps, int frames_every, bool images, const std::vector<std::pair<int, sim::Fault>>& faults,
                    uint64_t seed, MinedEpisode* out) {
  if (auto s = env.Reset(seed); !s.ok()) return s;
  policy::PolicyRunner runner(policy, adapter, instruction, exec_steps);
  data::EpisodeRecord& rec = out->record;
  rec.model_xml = env.model_xml();
  out->seed = seed;
  const sim::TaskSpec& spec = env.spec();
  for (int t = 0; t < spec.horizon_steps; ++t) {
    for (const auto& [fault_step, fault] : faults) {
      if (fault_step != t) continue;
      if (auto s = env.InjectFault(sim::FaultForEpisode(fault, seed)); !s.ok()) return s;
    }
    const bool frame = t % frames_every == 0;
    sim::Observation obs = env.Observe(frame && images);
    if (frame) {
      arbiter::Frame f;
      f.step = t;
      f.time_s = env.time_s();
      f.privileged = arbiter::SnapshotOf(env);
      if (images) f.images.push_back({"agentview_image", obs.images.at("agentview_image"), ""});
      out->frames.frames.push_back(std::move(f));
    }
    obs.images.clear();
    rec.states.push_back(env.GetFlatState());
    rec.eef_pose_W.push_back(env.EefPose_W());
    for (const auto& name : env.ObjectNames()) rec.object_poses_W[name].push_back(env.ObjectPose_W(name));
    for (const auto& [sig, v] : env.SubtaskSignals()) rec.subtask_term_signals[sig].push_back(v);
    auto a = runner.Act(obs);
    if (!a.ok()) return a.status();
    rec.observations.push_back(std::move(obs));
    auto r = env.Step(*a);
    if (!r.ok()) return r.status();
    rec.actions.push_back(*a);
    rec.target_pose_W.push_back(r->target_pose_W);
    rec.gripper_action.push_back((*a)[6]);
    rec.rewards.push_back(r->reward);
    rec.dones.push_back(r->success ? 1 : 0);
    rec.segment_kind.push_back(static_cast<int>(data::SegmentKind::kTask));
    if (r->success) {
      out->success = true;
      break;
    }
  }
  sim::Observation last = env.Observe(false);
  rec.observations.push_back(std::move(last));
  rec.success = out->success;
  // The analyst sees the final state too.
  arbiter::Frame f;
  f.step = static_cast<int>(rec.actions.size());
  f.time_s = env.time_s();
  f.privileged = arbiter::SnapshotOf(env);
  if (images) {
    sim::Observation o = env.Observe(true);
    f.images.push_back({"agentview_image", o.images.at("agentview_image"), ""});
  }
  out->frames.frames.push_back(std::move(f));
  out->frames.num_steps = static_cast<int>(rec.actions.size()) + 1;
  return absl::OkStatus();
}

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare mine: %s\n", s.ToString().c_str());
  return s.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

int RunMine(const std::vector<std::string>& argv) {
  std::vector<std::string> with_value = {"task", "model", "adapter", "n", "seed", "out", "workers", "threads",
                                         "backend", "frames_every", "exec", "timeout_s", "config_dir", "prompt_dir",
                                         "image_size", "fault"};
  for (const auto& f : ArbiterBackendOptions()) with_value.push_back(f);
  auto args = ParseArgs(argv, with_value, {"images", "episodes", "no_json_schema"});
  if (!args.ok()) return Fail(args.status());
  if (!args->Has("task") || !args->Has("model") || !args->Has("out")) {
    return Fail(absl::InvalidArgumentError("mine needs --task T --model DIR --out DIR"));
  }
  auto n = args->GetInt("n", 200);
  auto seed = args->GetInt("seed", 200000);
  auto workers = args->GetInt("workers", 1);
  auto threads = args->GetInt("threads", 1);
  auto frames_every = args->GetInt("frames_every", 5);
  auto exec = args->GetInt("exec", 0);
  auto timeout_s = args->GetDouble("timeout_s", 300);
  auto image_size = args->GetInt("image_size", sim::EnvOptions{}.image_width_px);
  for (const absl::Status& s : {n.status(), seed.status(), workers.status(), threads.status(), frames_every.status(),
                                exec.status(), timeout_s.status(), image_size.status()}) {
    if (!s.ok()) return Fail(s);
  }
  if (*n < 1 || *workers < 1 || *frames_every < 1) {
    return Fail(absl::InvalidArgumentError("--n, --workers and --frames_every must be at least 1"));
  }
  if (*image_size < 16 || *image_size > 1024) {
    return Fail(absl::InvalidArgumentError(absl::StrCat("--image_size must be in [16, 1024] pixels, got ", *image_size)));
  }
  std::vector<std::pair<int, sim::Fault>> faults;
  if (args->Has("fault")) {
    auto parsed = ParseFaultList(args->Get("fault"));
    if (!parsed.ok()) return Fail(parsed.status());
    faults = *std::move(parsed);
  }
  // The faults as the provenance of every mined failure and the summary name them.
  json faults_json = json::array();
  for (const auto& [step, f] : faults) {
    faults_json.push_back({{"kind", sim::FaultKindName(f.kind)}, {"step", step}, {"object", f.object},
                           {"magnitude", f.magnitude}});
  }
  const std::string config_dir = args->Get("config_dir", sim::DefaultTaskConfigDir());
  auto spec = sim::LoadTaskSpec(config_dir, args->Get("task"));
  if (!spec.ok()) return Fail(spec.status());
  for (const auto& [step, f] : faults) {
    if (step >= spec->horizon_steps) {
      return Fail(absl::InvalidArgumentError(absl::StrCat("--fault step ", step, " is past the ", spec->horizon_steps,
                                                          "-step horizon of ", spec->id)));
    }
  }
  const std::string backend = args->Get("backend", "oracle");
  auto catalog = arbiter::TaskCatalog::Load(config_dir, args->Get("prompt_dir"));
  if (!catalog.ok()) return Fail(catalog.status());
  auto settings = ArbiterBackendSettings(*args);
  if (!settings.ok()) return Fail(settings.status());
  auto analyst = arbiter::CreateAnalyst(backend, *settings, *catalog);
  if (!analyst.ok()) return Fail(analyst.status());
  const bool keep_episodes = args->Has("episodes");
  const bool images = args->Has("images") || keep_episodes || !(*analyst)->from_privileged_state();

  policy::PolicyOptions po;
  po.num_threads = *threads;
  auto policy = policy::Policy::Load(args->Get("model"), po);
  if (!policy.ok()) return Fail(policy.status());
  const std::string adapter = args->Get("adapter", spec->id);
  std::string instruction = spec->instruction;
  if (adapter != policy::kBaseAdapterId) {
    auto info = (*policy)->GetAdapter(adapter);
    if (!info.ok()) return Fail(info.status());
    if (!info->instruction.empty()) instruction = "";  // the adapter's own
  }
  const fs::path out = args->Get("out");
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) return Fail(absl::PermissionDeniedError(absl::StrCat(out.string(), ": ", ec.message())));

  // Stage 1: the rollouts.
  const double t0 = NowS();
  std::vector<MinedEpisode> episodes(*n);
  std::atomic<int> next{0}, done{0}, successes{0};
  std::mutex mu;
  absl::Status first_error;
  Progress progress(absl::StrCat("mine ", spec->id, "/", adapter), *n);
  auto worker = [&] {
    sim::EnvOptions env_options;
    env_options.image_width_px = env_options.image_height_px = *image_size;  // the analyst's frames only
    auto env = sim::Env::Create(*spec, env_options);
    if (!env.ok()) {
      std::lock_guard<std::mutex> l(mu);
      if (first_error.ok()) first_error = env.status();
      return;
    }
    for (int i = next++; i < *n; i = next++) {
      absl::Status s = RunOne(policy->get(), **env, adapter, instruction, *exec, *frames_every, images, faults,
                              static_cast<uint64_t>(*seed) + i, &episodes[i]);
      std::lock_guard<std::mutex> l(mu);
      if (!s.ok() && first_error.ok()) first_error = s;
      successes += episodes[i].success;
      const int d = ++done;
      progress.Update(d, absl::StrFormat("success %d/%d", successes.load(), d));
    }
  };
  std::vector<std::thread> pool;
  for (int w = 0; w < *workers; ++w) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  progress.Finish();
  if (!first_error.ok()) return Fail(first_error);
  const double rollout_s = NowS() - t0;

  data::DatasetWriterOptions wo;
  wo.env_name = augment::EnvNameFromTaskId(spec->id);  // robomimic env_args.env_name, e.g. "StackThree_D0"
  wo.task_id = spec->id;
  wo.env_kwargs_json = sim::EnvKwargsJson(*spec);
  wo.overwrite = true;
  wo.store_images = false;
  const std::string dataset = (out / "rollouts.hdf5").string();
  auto writer = data::DatasetWriter::Create(dataset, wo);
  if (!writer.ok()) return Fail(writer.status());
  for (const MinedEpisode& e : episodes) {
    if (auto s = (*writer)->AppendDemo(e.record); !s.ok()) return Fail(s);
  }
  if (auto s = (*writer)->Finalize(); !s.ok()) return Fail(s);

  // Stage 2: every failure through the analyst.
  const double t1 = NowS();
  std::vector<reset::MinedFailure> failures;
  std::map<std::string, int> by_strategy, by_object;
  int analysis_errors = 0;
  std::string labels_text;  // with --episodes
  int labels_skipped = 0;   // a model backend's undecided analyses (no acceptable answer) are not labels
  const int n_fail = *n - successes.load();
  Progress analysis(absl::StrCat("analyse ", backend), std::max(1, n_fail));
  int analysed = 0;
  for (size_t i = 0; i < episodes.size(); ++i) {
    MinedEpisode& e = episodes[i];
    if (e.success) continue;
    e.frames.episode_id = absl::StrCat(spec->id, "_seed", e.seed);
    e.frames.task.task_id = spec->id;
    e.frames.task.instruction = spec->instruction;
    arbiter::CallOptions call;
    call.deadline = absl::Now() + absl::Seconds(*timeout_s);
    auto a = (*analyst)->Analyze(e.frames, call);
    analysis.Update(++analysed);
    if (!a.ok()) {
      ++analysis_errors;
      std::fprintf(stderr, "\nflare mine: %s: %s\n", e.frames.episode_id.c_str(), a.status().ToString().c_str());
      continue;
    }
    ++by_strategy[arbiter::RecoveryStrategyName(a->recovery_strategy)];
    if (keep_episodes) {
      const std::string file = absl::StrCat("episodes/", e.frames.episode_id, ".json");
      if (auto s = arbiter::WriteEpisodeFile(e.frames, (out / file).string()); !s.ok()) return Fail(s);
      const bool reset = a->recovery_strategy == arbiter::RecoveryStrategy::kReset;
      const bool retry = a->recovery_strategy == arbiter::RecoveryStrategy::kRetry;
      // The oracle is undecided only when no skill covers the break: the labels' "unrecoverable".
      const bool out_of_scope =
          a->from_privileged_state && a->recovery_strategy == arbiter::RecoveryStrategy::kUndecided;
      if (reset || retry || out_of_scope) {
        const json line = {{"episode_id", e.frames.episode_id},
                           {"task_id", spec->id},
                           {"episode", file},
                           {"label", {{"recovery_strategy", reset ? "reset" : retry ? "retry" : "unrecoverable"},
                                      {"reset_object", reset ? json(a->reset_object) : json()},
                                      {"failure_timestep", a->failure_timestep}}},
                           {"fault", {{"source", "policy rollout"}, {"adapter", adapter}, {"seed", e.seed},
                                      {"faults", faults_json}, {"labelled_by", a->backend}}}};
        absl::StrAppend(&labels_text, line.dump(), "\n");
      } else {
        ++labels_skipped;
      }
    }
    if (a->recovery_strategy == arbiter::RecoveryStrategy::kReset) ++by_object[a->reset_object];
    reset::MinedFailure f;
    f.episode_id = e.frames.episode_id;
    f.task_id = spec->id;
    f.dataset_path = dataset;
    f.demo = absl::StrCat("demo_", i);
    f.analysis = *a;
    f.fault_json =
        json({{"source", "policy rollout"}, {"adapter", adapter}, {"seed", e.seed}, {"faults", faults_json}}).dump();
    failures.push_back(std::move(f));
  }
  analysis.Finish();
  // Every analysis is kept (analyses.jsonl); the mined failures stage 3 takes are the reset ones
  // (a retry analysis has no failure state to rebuild, and may carry failure_timestep -1).
  if (auto s = reset::WriteMinedFailures((out / "analyses.jsonl").string(), failures); !s.ok()) return Fail(s);
  std::vector<reset::MinedFailure> resets;
  for (const auto& f : failures) {
    if (f.analysis.recovery_strategy == arbiter::RecoveryStrategy::kReset) resets.push_back(f);
  }
  if (auto s = reset::WriteMinedFailures((out / "failures.jsonl").string(), resets); !s.ok()) return Fail(s);
  const double analysis_s = NowS() - t1;
  const std::string labels_path = (out / absl::StrCat("labels_", backend, ".jsonl")).string();
  if (keep_episodes) {
    if (auto s = arbiter::WriteFileAtomically(labels_path, labels_text); !s.ok()) return Fail(s);
  }

  const Interval ci = WilsonInterval(successes.load(), *n);
  const json summary = {{"task_id", spec->id},
                        {"adapter", adapter},
                        {"episodes", *n},
                        {"seeds", {*seed, *seed + *n - 1}},
                        {"successes", successes.load()},
                        {"success_wilson95", {ci.lo, ci.hi}},
                        {"failures", n_fail},
                        {"backend", (*analyst)->backend()},
                        {"from_privileged_state", (*analyst)->from_privileged_state()},
                        {"faults", faults_json},
                        {"strategies", by_strategy},
                        {"reset_objects", by_object},
                        {"analysis_errors", analysis_errors},
                        {"rollout_s", rollout_s},
                        {"analysis_s", analysis_s}};
  if (auto s = arbiter::WriteFileAtomically((out / "summary.json").string(), summary.dump(1) + "\n"); !s.ok()) {
    return Fail(s);
  }
  std::printf("mine %s/%s: %d episodes (seeds %d-%d), %d successes (%.1f%%, Wilson 95%% [%.1f, %.1f]), %d failures "
              "analysed by %s%s in %.1f s (+%.1f s rollouts)\n",
              spec->id.c_str(), adapter.c_str(), *n, *seed, *seed + *n - 1, successes.load(),
              100.0 * successes.load() / *n, 100 * ci.lo, 100 * ci.hi, n_fail, (*analyst)->backend().c_str(),
              (*analyst)->from_privileged_state() ? " (privileged simulator state)" : "", analysis_s, rollout_s);
  for (const auto& [k, v] : by_strategy) std::printf("  strategy %-10s %d\n", k.c_str(), v);
  for (const auto& [k, v] : by_object) std::printf("  reset object %-22s %d\n", k.c_str(), v);
  if (keep_episodes) {
    std::printf("episodes: %s (%d failures), labels from %s: %s (%d undecided left out)\n",
                (out / "episodes").string().c_str(), n_fail - analysis_errors, backend.c_str(), labels_path.c_str(),
                labels_skipped);
  }
  std::printf("rollouts: %s\nanalyses: %s\nmined failures (reset): %s (%zu)\n", dataset.c_str(),
              (out / "analyses.jsonl").string().c_str(), (out / "failures.jsonl").string().c_str(), resets.size());
  return 0;
}

const CommandRegistrar kMine("mine",
                             "mine --task T --model DIR [--adapter A] [--n 200] --out DIR [--backend oracle] "
                             "[--workers W] [--fault KIND:STEP[:OBJECT[:M]]] [--episodes [--image_size PX]]   reset pipeline stages 1-2: policy rollouts kept, failures analysed",
                             &RunMine);

}  // namespace
}  // namespace flare::cli
