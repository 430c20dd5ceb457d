// One closed-loop FLARE episode: the policy drives the simulator at 20 Hz (simulated) with action
// chunks; an asynchronous monitor watches; the recovery state machine swaps the task adapter for a
// reset skill's adapter and back. Pure C++ over the links of links.h.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/orchestrator/links.h"
#include "core/orchestrator/recovery_fsm.h"
#include "core/sim/stall_kick.h"
#include "core/sim/task_spec.h"

namespace flare::orch {

// The methods of the paper's tables.
enum class Method { kBase, kRetry, kFlare, kResetOnly, kOracle, kOracleResetOnly };
const char* MethodName(Method m);
absl::StatusOr<Method> ParseMethod(const std::string& name);
// Whether the method runs the monitor and reset skills.
bool MethodUsesMonitor(Method m);
// oracle and oracle_reset_only: the monitor is the oracle (privileged simulator state), never an MLLM.
bool MethodUsesOracle(Method m);

struct ScheduledFault {
  int step = 0;
  sim::Fault fault;
};

struct EpisodeSpec {
  std::string task_id;
  Method method = Method::kRetry;
  int trial = 0;
  uint64_t seed = 0;
  std::string task_adapter_id;
  std::map<std::string, std::string> reset_adapter_ids;  // object -> adapter
  int horizon_steps = 0;                                  // 0: the task's horizon
  std::vector<ScheduledFault> faults;
};

// kAsync: control never waits for the monitor; a verdict counts from the step it arrives at, so
// where a reset starts depends on how fast the machine is, and reruns of an episode differ.
// kLockstep: control waits for each frame's verdict (up to monitor_timeout_s) and it counts from the
// frame's own step: episodes repeat exactly. kAuto: lockstep for the oracle methods (their verdicts
// take microseconds and are an upper bound, so waiting costs nothing and their rows repeat trial for
// trial), async for the MLLM methods, whose latency is part of what they are measured on.
enum class MonitorTiming { kAuto, kLockstep, kAsync };
const char* MonitorTimingName(MonitorTiming t);
absl::StatusOr<MonitorTiming> ParseMonitorTiming(const std::string& name);
// Whether a method's episodes wait for each verdict under `timing`.
bool MonitorWaitsForVerdicts(MonitorTiming timing, Method m);

struct RunnerOptions {
  // Actions executed from each chunk before asking the policy again (1 = re-plan every step; at
  // most the chunk). The whole chunk measured best for the shipped stack_d0 adapter: 32/50 against
  // 26/50 re-planning every 5 steps and 23/50 every 2 (docs/policy.md).
  int replan_every_steps = 10;
  // A frame goes to the monitor every this many control steps.
  int monitor_every_steps = 5;
  // Hysteresis: an OOD reset starts only after this many consecutive verdicts naming the same
  // object; "scene valid" ends a reset after this many as well.
  int confirm_verdicts = 2;
  // Steps a reset skill may run before control returns to the task (the scripted reset experts
  // take 110-250 steps, docs/reset.md).
  int reset_budget_steps = 250;
  int max_resets = 3;            // resets per episode
  // When the runner takes a frame's verdict into account (MonitorTiming above).
  MonitorTiming monitor_timing = MonitorTiming::kAuto;
  double monitor_timeout_s = 5.0;  // a verdict slower than this marks the monitor unavailable
  int images_px = 84;              // monitor frames
  // Not in FLARE: kicks out of held-still fixed points in TASK mode (sim/stall_kick.h), for every
  // method alike; off by default (`flare eval --stall-kick`).
  sim::StallKick stall_kick;
};

// Per-step hook (videos, metrics). `mode` and `adapter` are those that produced the action.
struct StepInfo {
  int step = 0;
  Mode mode = Mode::kTask;
  std::string adapter_id;
  std::string last_verdict;
  bool success = false;
};
using StepHook = std::function<void(const StepInfo&)>;

struct EpisodeOutcome {
  bool success = false;
  FailureReason failure_reason = FailureReason::kNone;
  int steps = 0;
  int resets_started = 0;
  int resets_succeeded = 0;
  int adapter_swaps = 0;
  int stall_kicks = 0;
  bool monitor_unavailable = false;  // some verdict timed out or failed; the task went on
  std::vector<FsmEvent> events;
  // Latencies per call, in milliseconds.
  std::vector<double> policy_ms, sim_ms, monitor_ms, control_step_ms;
  double wall_s = 0;
};

// Runs one episode. `monitor` may be null for methods without one. A link error in the sim or the
// policy ends the run with that status (the farm decides whether to retry it elsewhere); monitor
// errors only mark the monitor unavailable.
absl::StatusOr<EpisodeOutcome> RunEpisode(const EpisodeSpec& spec, const sim::TaskSpec& task, SimLink& sim,
                                          PolicyLink& policy, MonitorLink* monitor, const RunnerOptions& options,
                                          const StepHook& hook = nullptr);

}  // namespace flare::orch
