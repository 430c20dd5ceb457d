// Closed-loop use of a Policy in-process: a PolicyRunner is one episode's session (the adapter it
// runs with and the queue of actions left from the last chunk), and RunRollouts evaluates an
// adapter on a task against the simulator core with no RPC in between.
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "core/common/stats.h"
#include "core/policy/policy.h"
#include "core/sim/stall_kick.h"
#include "core/sim/task_spec.h"
#include "core/sim/types.h"

namespace flare::policy {

class PolicyRunner {
 public:
  // `policy` must outlive the runner. exec_steps: actions executed from each chunk before the next
  // inference (clamped to [1, chunk]; 0 means the whole chunk).
  PolicyRunner(Policy* policy, std::string adapter_id, std::string instruction, int exec_steps = 0);

  // The next action for `obs`; runs inference when the queue is empty.
  absl::StatusOr<sim::Action> Act(const sim::Observation& obs);
  // Switches skill (e.g. task -> reset adapter): drops queued actions so the next Act re-plans.
  void SetAdapter(const std::string& adapter_id, const std::string& instruction);
  void Reset();  // drops queued actions (call after an environment reset)
  // Temporal ensembling (ACT's): infer at every step and execute the weighted mean of every live
  // chunk's action for this step, weight exp(-m * i) with i = 0 for the oldest chunk. m < 0 (the
  // default) turns it off: chunks run open-loop for exec_steps.
  void SetTemporalEnsemble(double m) { ensemble_m_ = m; }

  const std::string& adapter_id() const { return adapter_id_; }
  int inferences() const { return inferences_; }
  const std::vector<double>& inference_latencies_s() const { return latencies_s_; }

 private:
  Policy* policy_;
  std::string adapter_id_, instruction_;
  int exec_steps_;
  std::deque<sim::Action> queue_;
  double ensemble_m_ = -1;
  int64_t step_ = 0;
  std::deque<std::pair<int64_t, ActionChunk>> live_;  // (step it was inferred at, chunk)
  int inferences_ = 0;
  std::vector<double> latencies_s_;
};

struct RolloutOptions {
  std::string adapter_id;
  int n = 50;
  uint64_t seed0 = 100000;  // episode i resets with seed0 + i (demos use seeds from 0)
  int exec_steps = 0;       // see PolicyRunner
  double ensemble_m = -1;   // PolicyRunner::SetTemporalEnsemble; < 0 off
  int workers = 1;          // episodes in parallel threads, one Env each, one shared Policy
  std::string video_dir;    // when set, the first video_count episodes are recorded as MP4
  int video_count = 3;
  // When set, the first trace_count episodes each write <trace_dir>/<task>_<adapter>_seed<S>.csv: one
  // row per control step with the low_dim observation and the action taken (for diagnosis).
  std::string trace_dir;
  int trace_count = 3;
  // When non-empty, episode i starts from start_states[i % size] ([time, qpos, qvel], restored
  // after Reset(seed0 + i)) instead of the seed's scene; with home_arm the arm is then moved to
  // its home pose (Env::HomeArm), the objects kept.
  std::vector<std::vector<double>> start_states;
  bool home_arm = false;
  // With start_states: settle the scene first with the arm held (sim::SettleWithArmHeld, after
  // home_arm), as the closed loop starts a reset only once the object rests.
  bool settle_start = false;
  // Faults injected into every episode, each (step, fault) just before that step's observation, as
  // `flare eval --fault` does; the fault's random direction is drawn from its seed mixed with the
  // episode's, so each episode gets its own and a rerun the same.
  std::vector<std::pair<int, sim::Fault>> faults;
  // Run-time kicks out of held-still fixed points (sim/stall_kick.h); off by default.
  sim::StallKick stall_kick;
  std::function<void(int done, int successes)> on_episode;
};

struct EpisodeOutcome {
  uint64_t seed = 0;
  bool success = false;
  int steps = 0;
  int stall_kicks = 0;  // RolloutOptions::stall_kick kicks made
};

struct RolloutReport {
  int trials = 0, successes = 0;
  Interval wilson95;
  std::vector<EpisodeOutcome> episodes;  // in seed order
  std::vector<double> inference_latencies_s;  // every Infer call (wall clock, in-process)
  double seconds = 0;
};

absl::StatusOr<RolloutReport> RunRollouts(Policy* policy, const sim::TaskSpec& spec, const RolloutOptions& options);

}  // namespace flare::policy
