#include "core/orchestrator/episode.h"
#include "core/common/clock.h"

#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <optional>
#include <thread>

#include "absl/cleanup/cleanup.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace flare::orch {

const char* MethodName(Method m) {
  switch (m) {
    case Method::kBase: return "base";
    case Method::kRetry: return "retry";
    case Method::kFlare: return "flare";
    case Method::kResetOnly: return "reset_only";
    case Method::kOracle: return "oracle";
    case Method::kOracleResetOnly: return "oracle_reset_only";
  }
  return "?";
}

absl::StatusOr<Method> ParseMethod(const std::string& name) {
  for (Method m : {Method::kBase, Method::kRetry, Method::kFlare, Method::kResetOnly, Method::kOracle,
                   Method::kOracleResetOnly}) {
    if (name == MethodName(m)) return m;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown method '", name, "' (known: base, retry, flare, reset_only, oracle, oracle_reset_only)"));
}

bool MethodUsesMonitor(Method m) {
  return m == Method::kFlare || m == Method::kResetOnly || m == Method::kOracle || m == Method::kOracleResetOnly;
}

bool MethodUsesOracle(Method m) { return m == Method::kOracle || m == Method::kOracleResetOnly; }

const char* MonitorTimingName(MonitorTiming t) {
  switch (t) {
    case MonitorTiming::kAuto: return "auto";
    case MonitorTiming::kLockstep: return "lockstep";
    case MonitorTiming::kAsync: return "async";
  }
  return "?";
}

absl::StatusOr<MonitorTiming> ParseMonitorTiming(const std::string& name) {
  for (MonitorTiming t : {MonitorTiming::kAuto, MonitorTiming::kLockstep, MonitorTiming::kAsync}) {
    if (name == MonitorTimingName(t)) return t;
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown monitor timing '", name, "' (known: auto, lockstep, async)"));
}

bool MonitorWaitsForVerdicts(MonitorTiming timing, Method m) {
  if (timing == MonitorTiming::kAuto) return MethodUsesOracle(m);
  return timing == MonitorTiming::kLockstep;
}

const char* VerdictKindName(MonitorVerdict::Kind k) {
  switch (k) {
    case MonitorVerdict::Kind::kContinue: return "continue";
    case MonitorVerdict::Kind::kReset: return "reset";
    case MonitorVerdict::Kind::kSceneValid: return "scene_valid";
    case MonitorVerdict::Kind::kUnrecoverable: return "unrecoverable";
    case MonitorVerdict::Kind::kUndecided: return "undecided";
  }
  return "?";
}

namespace {

using ::flare::NowS;

// Runs MonitorLink::Judge on its own thread. Submit replaces a query still waiting (the newest
// frame wins); results carry the epoch of their query so verdicts from before an adapter swap can be
// told apart.
class AsyncMonitor {
 public:
  struct Result {
    int epoch = 0;
    absl::StatusOr<MonitorVerdict> verdict;
  };

  explicit AsyncMonitor(MonitorLink& link) : link_(link), worker_([this] { Loop(); }) {}
  ~AsyncMonitor() {
    {
      std::lock_guard<std::mutex> l(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    worker_.join();
  }

  void Submit(MonitorQuery q, int epoch) {
    {
      std::lock_guard<std::mutex> l(mu_);
      pending_ = std::make_pair(std::move(q), epoch);
      submitted_at_s_ = NowS();
    }
    cv_.notify_all();
  }

  std::vector<Result> Poll() {
    std::lock_guard<std::mutex> l(mu_);
    std::vector<Result> out(results_.begin(), results_.end());
    results_.clear();
    return out;
  }

  // Waits until the last submitted query has been answered, or the timeout passes (false).
  bool WaitIdle(double timeout_s) {
    std::unique_lock<std::mutex> l(mu_);
    return done_cv_.wait_for(l, std::chrono::duration<double>(timeout_s),
                             [this] { return !pending_ && !busy_; });
  }

  // Seconds the query in flight (or waiting) has been outstanding; 0 when idle.
  double OutstandingS() {
    std::lock_guard<std::mutex> l(mu_);
    if (busy_) return NowS() - busy_since_s_;  // the query being judged now
    return pending_ ? NowS() - submitted_at_s_ : 0.0;
  }

 private:
  void Loop() {
    std::unique_lock<std::mutex> l(mu_);
    while (true) {
      cv_.wait(l, [this] { return stop_ || pending_.has_value(); });
      if (stop_) return;
      auto [q, epoch] = std::move(*pending_);
      pending_.reset();
      busy_ = true;
      busy_since_s_ = NowS();
      l.unlock();
      const double t0 = NowS();
      absl::StatusOr<MonitorVerdict> v = link_.Judge(q);
      if (v.ok()) {
        v->latency_ms = (NowS() - t0) * 1e3;
        v->frame_step = q.frame.step;
      }
      l.lock();
      busy_ = false;
      results_.push_back({epoch, std::move(v)});
      done_cv_.notify_all();
    }
  }

  MonitorLink& link_;
  std::mutex mu_;
  std::condition_variable cv_, done_cv_;
  std::optional<std::pair<MonitorQuery, int>> pending_;
  std::deque<Result> results_;
  bool busy_ = false;
  bool stop_ = false;
  double submitted_at_s_ = 0;
  double busy_since_s_ = 0;
  std::thread worker_;  // last: starts after the members it uses
};

std::string Describe(const MonitorVerdict& v) {
  return absl::StrFormat("%s%s%s conf=%.2f @%d: %s", VerdictKindName(v.kind), v.reset_object.empty() ? "" : " ",
                         v.reset_object, v.confidence, v.frame_step, v.rationale);
}

}  // namespace

absl::StatusOr<EpisodeOutcome> RunEpisode(const EpisodeSpec& spec, const sim::TaskSpec& task, SimLink& sim,
                                          PolicyLink& policy, MonitorLink* monitor, const RunnerOptions& options,
                                          const StepHook& hook) {
  if (options.replan_every_steps < 1 || options.monitor_every_steps < 1 || options.confirm_verdicts < 1 ||
      options.reset_budget_steps < 1 || options.max_resets < 0) {
    return absl::InvalidArgumentError("runner options: replan, monitor period, confirmations and budgets must be >= 1");
  }
  if (absl::Status s = sim::ValidateStallKick(options.stall_kick); !s.ok()) return s;
  EpisodeOutcome out;
  const double t_start = NowS();
  auto wall = [&] { return NowS() - t_start; };
  const int horizon = spec.horizon_steps > 0 ? spec.horizon_steps : task.horizon_steps;

  double t0 = NowS();
  absl::StatusOr<sim::Observation> obs = sim.Reset(spec.task_id, spec.seed);
  if (!obs.ok()) return obs.status();
  out.sim_ms.push_back((NowS() - t0) * 1e3);

  RecoveryFsm fsm;
  (void)fsm.Fire(Trigger::kBegin, 0, wall());

  std::string adapter = spec.task_adapter_id;
  std::string instruction = task.instruction;
  std::vector<sim::Action> chunk;
  size_t chunk_pos = 0;
  bool reset_history = true;
  int epoch = 0;  // bumps at every adapter swap
  int reset_steps = 0;
  std::string candidate;  // hysteresis: the verdict being confirmed ("reset:<obj>", "valid", "unrecoverable")
  int candidate_count = 0;
  std::string last_verdict;
  Pose kick_target_W;  // where the stall kick in progress drives the hand
  int kick_steps = 0;

  const bool use_monitor = monitor != nullptr && MethodUsesMonitor(spec.method);
  const bool lockstep = MonitorWaitsForVerdicts(options.monitor_timing, spec.method);
  std::optional<AsyncMonitor> mon;
  if (use_monitor) mon.emplace(*monitor);
  // On every way out: end the links' episode first (unblocks a monitor call in flight), then stop
  // the monitor thread.
  absl::Cleanup end_episode = [&] {
    policy.EndEpisode();
    if (use_monitor) monitor->EndEpisode();
    mon.reset();
  };

  auto instruction_for = [&](const std::string& object) {
    for (const auto& skill : task.reset_skills)
      if (skill.object == object) return skill.instruction;
    return task.instruction;
  };
  // Swaps adapters: SWAP_* then the other adapter is active; the policy's history is cleared.
  auto swap_to = [&](const std::string& new_adapter, const std::string& new_instruction, int step) {
    adapter = new_adapter;
    instruction = new_instruction;
    chunk.clear();
    chunk_pos = 0;
    reset_history = true;
    ++epoch;
    ++out.adapter_swaps;
    candidate.clear();
    candidate_count = 0;
    (void)fsm.Fire(Trigger::kSwapDone, step, wall());
  };

  int step = 0;
  for (; step < horizon && !fsm.terminal(); ++step) {
    const double step_t0 = NowS();
    for (const ScheduledFault& f : spec.faults) {
      if (f.step == step) {
        if (absl::Status s = sim.InjectFault(f.fault); !s.ok()) return s;
      }
    }

    if (use_monitor) {
      if (step % options.monitor_every_steps == 0) {
        t0 = NowS();
        absl::StatusOr<MonitorFrame> frame = sim.Frame(monitor->NeedsImages());
        if (!frame.ok()) return frame.status();
        out.sim_ms.push_back((NowS() - t0) * 1e3);
        MonitorQuery q;
        q.task_id = spec.task_id;
        q.frame = std::move(*frame);
        q.frame.step = step;
        q.resetting = fsm.mode() == Mode::kReset;
        q.reset_object = fsm.reset_object();
        mon->Submit(std::move(q), epoch);
        if (lockstep && !mon->WaitIdle(options.monitor_timeout_s)) out.monitor_unavailable = true;
      }
      if (mon->OutstandingS() > options.monitor_timeout_s) out.monitor_unavailable = true;
      for (AsyncMonitor::Result& r : mon->Poll()) {
        if (!r.verdict.ok()) {
          out.monitor_unavailable = true;
          continue;
        }
        if (r.epoch != epoch) continue;  // judged before the last swap
        const MonitorVerdict& v = *r.verdict;
        out.monitor_ms.push_back(v.latency_ms);
        last_verdict = Describe(v);
        std::string key;
        if (fsm.mode() == Mode::kTask) {
          if (v.kind == MonitorVerdict::Kind::kReset) key = "reset:" + v.reset_object;
          if (v.kind == MonitorVerdict::Kind::kUnrecoverable) key = "unrecoverable";
        } else if (fsm.mode() == Mode::kReset) {
          if (v.kind == MonitorVerdict::Kind::kSceneValid || v.kind == MonitorVerdict::Kind::kContinue) key = "valid";
          if (v.kind == MonitorVerdict::Kind::kUnrecoverable) key = "unrecoverable";
        }
        if (key.empty() || key != candidate) {
          candidate = key;
          candidate_count = key.empty() ? 0 : 1;
        } else {
          ++candidate_count;
        }
        if (candidate.empty() || candidate_count < options.confirm_verdicts) continue;
        if (candidate == "unrecoverable") {
          (void)fsm.Fire(Trigger::kUnrecoverable, step, wall(), "", last_verdict);
          break;
        }
        if (candidate == "valid") {
          (void)fsm.Fire(Trigger::kSceneValid, step, wall(), "", last_verdict);
          swap_to(spec.task_adapter_id, task.instruction, step);
          continue;
        }
        const std::string object = candidate.substr(6);
        auto it = spec.reset_adapter_ids.find(object);
        if (it == spec.reset_adapter_ids.end()) {
          // No skill for it: the paper's scope-out (too large, out of reach). Keep going.
          candidate.clear();
          candidate_count = 0;
          continue;
        }
        if (fsm.resets_started() >= options.max_resets) {
          (void)fsm.Fire(Trigger::kResetLimit, step, wall(), object, last_verdict);
          break;
        }
        (void)fsm.Fire(Trigger::kOodConfirmed, step, wall(), object, last_verdict);
        reset_steps = 0;
        swap_to(it->second, instruction_for(object), step);
      }
      if (fsm.terminal()) break;
    }

    if (fsm.mode() == Mode::kReset && reset_steps >= options.reset_budget_steps) {
      (void)fsm.Fire(Trigger::kResetBudgetSpent, step, wall(), "", "");
      swap_to(spec.task_adapter_id, task.instruction, step);
    }

    // A hand held still too long in TASK is kicked off its fixed point, then the policy re-plans.
    const bool kick_due = fsm.mode() == Mode::kTask && sim::StallKickDue(options.stall_kick, *obs, out.stall_kicks);
    std::optional<sim::Action> kick_action;
    if (kick_due || fsm.mode() == Mode::kPerturb) {
      absl::StatusOr<Pose> X_WE = sim::EefPoseOfObservation(*obs);
      if (!X_WE.ok()) return X_WE.status();
      if (kick_due) {
        kick_target_W = sim::StallKickTarget(*X_WE, options.stall_kick.distance_m, spec.seed, out.stall_kicks);
        kick_steps = 0;
        ++out.stall_kicks;
        (void)fsm.Fire(Trigger::kStalled, step, wall());
      }
      if (kick_steps < options.stall_kick.max_steps) {
        kick_action = sim::StallKickAction(options.stall_kick, *X_WE, kick_target_W);
      }
      if (kick_action) {
        ++kick_steps;
      } else {
        (void)fsm.Fire(Trigger::kPerturbDone, step, wall());
        chunk.clear();  // plan afresh from where the kick left the hand
        chunk_pos = 0;
      }
    }

    if (!kick_action &&
        (chunk_pos >= chunk.size() || chunk_pos >= static_cast<size_t>(options.replan_every_steps))) {
      PolicyQuery pq;
      pq.adapter_id = adapter;
      pq.instruction = instruction;
      pq.observation = *obs;
      pq.seed = spec.seed * 1000003ULL + static_cast<uint64_t>(step);
      pq.reset_history = reset_history;
      t0 = NowS();
      absl::StatusOr<std::vector<sim::Action>> c = policy.Infer(pq);
      if (!c.ok()) return c.status();
      if (c->empty()) return absl::InternalError(absl::StrCat("policy returned an empty chunk for '", adapter, "'"));
      out.policy_ms.push_back((NowS() - t0) * 1e3);
      chunk = std::move(*c);
      chunk_pos = 0;
      reset_history = false;
    }
    const Mode acting_mode = fsm.mode();
    t0 = NowS();
    absl::StatusOr<SimStepOut> so = sim.Step(kick_action ? *kick_action : chunk[chunk_pos++]);
    if (!so.ok()) return so.status();
    out.sim_ms.push_back((NowS() - t0) * 1e3);
    obs = std::move(so->observation);
    if (acting_mode == Mode::kReset) ++reset_steps;
    if (hook) hook({step, acting_mode, adapter, last_verdict, so->success});
    out.control_step_ms.push_back((NowS() - step_t0) * 1e3);
    if (so->success) {
      (void)fsm.Fire(Trigger::kTaskSuccess, step + 1, wall());
      ++step;
      break;
    }
  }
  if (!fsm.terminal()) (void)fsm.Fire(Trigger::kHorizon, step, wall());

  out.success = fsm.mode() == Mode::kSuccess;
  out.failure_reason = fsm.failure_reason();
  out.steps = step;
  out.resets_started = fsm.resets_started();
  out.resets_succeeded = fsm.resets_succeeded();
  out.events = fsm.events();
  out.wall_s = wall();
  return out;
}

}  // namespace flare::orch
