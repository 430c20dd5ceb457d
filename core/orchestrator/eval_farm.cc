#include "core/orchestrator/eval_farm.h"
#include "core/common/clock.h"
#include "core/common/seed.h"

#include <atomic>
#include <chrono>
#include <deque>
#include <filesystem>
#include <mutex>
#include <set>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/data/video_writer.h"
#include "core/sim/task_spec.h"
#include "nlohmann/json.hpp"

namespace flare::orch {
namespace {

using json = nlohmann::json;

using ::flare::NowS;

std::string EventsJson(const std::vector<FsmEvent>& events) {
  json a = json::array();
  for (const FsmEvent& e : events) {
    a.push_back({{"sim_step", e.sim_step},
                 {"wall_s", e.wall_s},
                 {"from", ModeName(e.from)},
                 {"to", ModeName(e.to)},
                 {"trigger", TriggerName(e.trigger)},
                 {"object", e.object},
                 {"verdict", e.verdict}});
  }
  return a.dump();
}

struct Job {
  std::string task_id;
  Method method;
  int trial;
  uint64_t seed;
  int attempts = 0;  // infrastructure faults so far
};

}  // namespace

uint64_t EpisodeSeed(uint64_t base_seed, const std::string& task_id, int trial) {
  uint64_t h = 1469598103934665603ULL;  // FNV-1a of the task id: stable across platforms
  for (unsigned char c : task_id) h = (h ^ c) * 1099511628211ULL;
  return SplitMix64(SplitMix64(base_seed ^ h) + static_cast<uint64_t>(trial)) & 0x7FFFFFFFFFFFULL;
}

bool IsInfrastructureFault(const absl::Status& s) {
  switch (s.code()) {
    case absl::StatusCode::kUnavailable:
    case absl::StatusCode::kDeadlineExceeded:
    case absl::StatusCode::kAborted:
    case absl::StatusCode::kCancelled:
    case absl::StatusCode::kUnknown:
      return true;
    default:
      return false;
  }
}

std::string SpecJson(const EvalSpec& spec) {
  json j;
  j["tasks"] = spec.task_ids;
  json methods = json::array();
  for (Method m : spec.methods) methods.push_back(MethodName(m));
  j["methods"] = methods;
  j["trials"] = spec.trials;
  j["base_seed"] = spec.base_seed;
  j["horizon_steps"] = spec.horizon_steps;
  json adapters = json::object();
  for (const auto& [task, by_method] : spec.adapters) {
    for (const auto& [m, a] : by_method) {
      adapters[task][MethodName(m)] = {{"task", a.task_adapter_id}, {"reset", a.reset_adapter_ids}};
    }
  }
  j["adapters"] = adapters;
  json faults = json::array();
  for (const ScheduledFault& f : spec.faults) {
    faults.push_back({{"step", f.step}, {"kind", sim::FaultKindName(f.fault.kind)}, {"object", f.fault.object},
                      {"magnitude", f.fault.magnitude}});
  }
  j["faults"] = faults;
  const RunnerOptions& r = spec.runner;
  j["runner"] = {{"replan_every_steps", r.replan_every_steps}, {"monitor_every_steps", r.monitor_every_steps},
                 {"confirm_verdicts", r.confirm_verdicts},     {"reset_budget_steps", r.reset_budget_steps},
                 {"max_resets", r.max_resets},                 {"monitor_timing", MonitorTimingName(r.monitor_timing)}};
  // Only when on, so the digest of every spec without it stays what it was.
  if (r.stall_kick.enabled()) {
    j["runner"]["stall_kick"] = {{"still_steps", r.stall_kick.still_steps}, {"distance_m", r.stall_kick.distance_m},
                                 {"gripper", r.stall_kick.gripper},       {"max_steps", r.stall_kick.max_steps},
                                 {"max_kicks", r.stall_kick.max_kicks}};
  }
  return j.dump();
}

std::string SpecDigest(const EvalSpec& spec) {
  uint64_t h = 0xcbf29ce484222325ULL;  // FNV-1a, 64 bits
  for (const unsigned char c : SpecJson(spec)) {
    h ^= c;
    h *= 0x100000001b3ULL;
  }
  return absl::StrFormat("%08x", static_cast<uint32_t>(h ^ (h >> 32)));
}

absl::Status ValidateSpec(const EvalSpec& spec, const std::string& config_dir, const FarmLinks& links) {
  if (spec.evaluation_id.empty()) return absl::InvalidArgumentError("evaluation id is empty");
  if (spec.task_ids.empty()) return absl::InvalidArgumentError("no tasks to evaluate");
  if (spec.methods.empty()) return absl::InvalidArgumentError("no methods to evaluate");
  if (spec.trials < 1) return absl::InvalidArgumentError(absl::StrCat("trials must be >= 1, got ", spec.trials));
  if (spec.max_concurrent < 1) {
    return absl::InvalidArgumentError(absl::StrCat("max concurrency must be >= 1, got ", spec.max_concurrent));
  }
  if (links.num_sim_replicas < 1) return absl::InvalidArgumentError("no simulator replicas");
  if (spec.horizon_steps < 0) {
    return absl::InvalidArgumentError(absl::StrCat("horizon must be >= 0 steps, got ", spec.horizon_steps));
  }
  for (const std::string& task : spec.task_ids) {
    absl::StatusOr<sim::TaskSpec> ts = sim::LoadTaskSpec(config_dir, task);
    if (!ts.ok()) return ts.status();
    for (Method m : spec.methods) {
      auto t = spec.adapters.find(task);
      const MethodAdapters* a = nullptr;
      if (t != spec.adapters.end()) {
        auto it = t->second.find(m);
        if (it != t->second.end()) a = &it->second;
      }
      if (a == nullptr || a->task_adapter_id.empty()) {
        return absl::InvalidArgumentError(absl::StrCat("method '", MethodName(m), "' on task '", task,
                                                       "' has no task adapter"));
      }
      // A task without reset skills (stack_d0) runs the monitor with nothing to reset.
      if (MethodUsesMonitor(m) && !ts->reset_skills.empty() && a->reset_adapter_ids.empty()) {
        return absl::InvalidArgumentError(absl::StrCat("method '", MethodName(m), "' on task '", task,
                                                       "' needs reset adapters and has none"));
      }
      if (links.check_adapter) {
        if (absl::Status s = links.check_adapter(a->task_adapter_id); !s.ok()) return s;
        for (const auto& [obj, id] : a->reset_adapter_ids) {
          if (absl::Status s = links.check_adapter(id); !s.ok()) return s;
        }
      }
    }
  }
  for (const ScheduledFault& f : spec.faults) {
    if (f.step < 0) return absl::InvalidArgumentError(absl::StrCat("fault step must be >= 0, got ", f.step));
  }
  return absl::OkStatus();
}

absl::StatusOr<FarmStats> RunEvaluation(const EvalSpec& spec, const std::string& config_dir, const FarmLinks& links,
                                        ResultsDb& db, const ProgressFn& progress) {
  if (absl::Status s = ValidateSpec(spec, config_dir, links); !s.ok()) return s;
  if (absl::Status s = db.RegisterEvaluation(spec.evaluation_id, SpecJson(spec)); !s.ok()) return s;
  absl::StatusOr<std::set<EpisodeKey>> finished = db.FinishedEpisodes(spec.evaluation_id);
  if (!finished.ok()) return finished.status();

  std::map<std::string, sim::TaskSpec> tasks;
  for (const std::string& t : spec.task_ids) tasks[t] = *sim::LoadTaskSpec(config_dir, t);

  std::deque<Job> queue;
  FarmStats stats;
  FarmProgress prog;
  prog.total = static_cast<int>(spec.task_ids.size() * spec.methods.size()) * spec.trials;
  // Trials outermost, so an interrupted run has covered every (task, method) a little.
  for (int trial = 0; trial < spec.trials; ++trial) {
    for (const std::string& task : spec.task_ids) {
      for (Method m : spec.methods) {
        if (finished->count({task, MethodName(m), trial})) {
          ++stats.skipped;
          continue;
        }
        queue.push_back({task, m, trial, EpisodeSeed(spec.base_seed, task, trial)});
      }
    }
  }
  // Count what an earlier run stored, so progress and the running rate include it.
  if (stats.skipped > 0) {
    absl::StatusOr<std::vector<EpisodeRow>> rows = db.Episodes(spec.evaluation_id);
    if (!rows.ok()) return rows.status();
    for (const EpisodeRow& r : *rows) {
      ++prog.done;
      if (r.outcome != "error") ++prog.counted;
      if (r.outcome == "success") ++prog.successes;
    }
  }
  prog.skipped = stats.skipped;
  if (!spec.out_dir.empty() && spec.videos_per_cell > 0) {
    std::error_code ec;
    std::filesystem::create_directories(spec.out_dir + "/videos", ec);
    if (ec) return absl::InternalError(absl::StrCat("cannot create ", spec.out_dir, "/videos: ", ec.message()));
  }

  std::mutex mu;
  absl::Status fatal = absl::OkStatus();
  const double t0 = NowS();
  int run_this_time = 0;
  const int workers = std::min<int>(spec.max_concurrent, std::max<size_t>(1, queue.size()));

  auto worker = [&](int w) {
    std::map<int, std::unique_ptr<SimLink>> sims;  // replica -> link, made on first use
    std::unique_ptr<PolicyLink> policy;
    std::map<Method, std::unique_ptr<MonitorLink>> monitors;
    while (true) {
      Job job;
      {
        std::lock_guard<std::mutex> l(mu);
        if (queue.empty() || !fatal.ok()) return;
        job = queue.front();
        queue.pop_front();
      }
      // Attempt k of a job runs on replica (w + k) mod R: a retry lands elsewhere when R > 1.
      const int replica = (w + job.attempts) % links.num_sim_replicas;
      absl::Status link_status = absl::OkStatus();
      if (!sims.count(replica)) {
        absl::StatusOr<std::unique_ptr<SimLink>> s = links.make_sim(replica);
        if (s.ok()) sims[replica] = std::move(*s);
        else link_status = s.status();
      }
      if (link_status.ok() && policy == nullptr) {
        absl::StatusOr<std::unique_ptr<PolicyLink>> p = links.make_policy();
        if (p.ok()) policy = std::move(*p);
        else link_status = p.status();
      }
      MonitorLink* monitor = nullptr;
      if (link_status.ok() && MethodUsesMonitor(job.method) && links.make_monitor) {
        if (!monitors.count(job.method)) {
          absl::StatusOr<std::unique_ptr<MonitorLink>> m = links.make_monitor(job.method);
          if (m.ok()) monitors[job.method] = std::move(*m);
          else link_status = m.status();
        }
        if (link_status.ok()) monitor = monitors[job.method].get();
      }

      const MethodAdapters& ad = spec.adapters.at(job.task_id).at(job.method);
      EpisodeSpec es;
      es.task_id = job.task_id;
      es.method = job.method;
      es.trial = job.trial;
      es.seed = job.seed;
      es.task_adapter_id = ad.task_adapter_id;
      es.horizon_steps = spec.horizon_steps;
      if (MethodUsesMonitor(job.method)) es.reset_adapter_ids = ad.reset_adapter_ids;
      es.faults = spec.faults;
      for (ScheduledFault& f : es.faults) f.fault = sim::FaultForEpisode(f.fault, job.seed);

      EpisodeRow row;
      row.evaluation_id = spec.evaluation_id;
      row.task_id = job.task_id;
      row.method = MethodName(job.method);
      row.trial = job.trial;
      row.seed = job.seed;
      row.infra_retries = job.attempts;
      row.had_fault = !spec.faults.empty();

      absl::StatusOr<EpisodeOutcome> outcome = absl::UnknownError("episode not run");
      if (!link_status.ok()) outcome = link_status;
      if (link_status.ok()) {
        SimLink& sim = *sims[replica];
        row.worker = sim.Name();
        std::unique_ptr<data::VideoWriter> video;
        std::string video_path;
        StepHook hook;
        if (job.trial < spec.videos_per_cell && !spec.out_dir.empty()) {
          video_path = absl::StrCat(spec.out_dir, "/videos/", job.task_id, "_", row.method, "_trial", job.trial, ".mp4");
          absl::StatusOr<std::unique_ptr<data::VideoWriter>> vw = data::VideoWriter::Create(video_path, 256, 256, 20);
          if (vw.ok()) video = std::move(*vw);
          hook = [&](const StepInfo& info) {
            if (video == nullptr) return;
            absl::StatusOr<sim::Image> img = sim.Render("agentview", 256, 256);
            if (!img.ok()) return;
            (void)video->AddFrame(*img, {absl::StrCat(job.task_id, " / ", row.method, "  step ", info.step),
                                          absl::StrCat("mode ", ModeName(info.mode), "  adapter ", info.adapter_id),
                                          absl::StrCat("verdict: ", info.last_verdict.substr(0, 40))});
          };
        }
        if (links.on_in_flight) links.on_in_flight(+1);
        outcome = RunEpisode(es, tasks.at(job.task_id), sim, *policy, monitor, spec.runner, hook);
        if (links.on_in_flight) links.on_in_flight(-1);
        if (video != nullptr && outcome.ok() && video->num_frames() > 0 && video->Close().ok()) {
          row.video_path = video_path;
        }
      }
      if (!outcome.ok() && IsInfrastructureFault(outcome.status()) && job.attempts < spec.max_infra_retries) {
        // The worker's links to that replica are suspect: drop them so the next use reconnects.
        sims.erase(replica);
        policy.reset();
        monitors.clear();
        if (links.on_infra_retry) links.on_infra_retry(job.task_id, row.method);
        std::lock_guard<std::mutex> l(mu);
        ++stats.infra_retries;
        ++job.attempts;
        queue.push_back(job);
        continue;
      }
      if (outcome.ok()) {
        row.outcome = outcome->success ? "success" : "failure";
        row.failure_reason = outcome->success ? "" : FailureReasonName(outcome->failure_reason);
        row.steps = outcome->steps;
        row.resets_started = outcome->resets_started;
        row.resets_succeeded = outcome->resets_succeeded;
        row.adapter_swaps = outcome->adapter_swaps;
        row.monitor_unavailable = outcome->monitor_unavailable;
        row.wall_s = outcome->wall_s;
        row.events_json = EventsJson(outcome->events);
      } else {
        row.outcome = "error";
        row.failure_reason = FailureReasonName(FailureReason::kServiceFault);
        row.error = std::string(outcome.status().message());
      }
      absl::Status ins = db.InsertEpisode(row);
      if (ins.ok() && links.on_episode) links.on_episode(row, outcome.ok() ? &*outcome : nullptr);
      std::lock_guard<std::mutex> l(mu);
      if (!ins.ok()) {
        fatal = ins;
        return;
      }
      ++stats.episodes_run;
      ++run_this_time;
      ++prog.done;
      if (row.outcome != "error") ++prog.counted;
      if (row.outcome == "success") ++prog.successes;
      const double elapsed = NowS() - t0;
      const int remaining = prog.total - prog.done;
      prog.eta_s = run_this_time > 0 ? elapsed / run_this_time * remaining : 0;
      prog.latest = &row;
      if (progress) progress(prog);
      prog.latest = nullptr;
    }
  };

  std::vector<std::thread> threads;
  for (int w = 0; w < workers; ++w) threads.emplace_back(worker, w);
  for (std::thread& t : threads) t.join();
  stats.wall_s = NowS() - t0;
  if (!fatal.ok()) return fatal;
  return stats;
}

}  // namespace flare::orch
