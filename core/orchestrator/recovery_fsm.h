// The recovery state machine of one closed-loop episode (FLARE's orchestration):
//   START -> TASK -> (OOD confirmed for object j) SWAP_TO_RESET -> RESET(j)
//         -> (scene valid | reset step budget spent) SWAP_TO_TASK -> TASK -> ... -> SUCCESS | FAILURE
// In-distribution errors need no transition: the retry-capable task adapter handles them. With a
// stall kick configured (sim/stall_kick.h; not in FLARE), a hand held still too long in TASK
// goes TASK -> (stalled) PERTURB -> (perturb_done) TASK.
// The table below is the whole behaviour; RecoveryFsm only looks rules up and records events.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace flare::orch {

enum class Mode { kStart, kTask, kSwapToReset, kReset, kSwapToTask, kPerturb, kSuccess, kFailure };
enum class Trigger {
  kBegin,            // the episode's first observation is in
  kOodConfirmed,     // the monitor named a resettable object often enough (hysteresis passed)
  kSwapDone,         // the other adapter is active
  kSceneValid,       // the monitor reports the scene valid again during a reset
  kResetBudgetSpent, // the reset skill ran out of steps
  kTaskSuccess,      // the task's success check holds
  kHorizon,          // the episode's step budget is spent
  kUnrecoverable,    // the monitor or the scene says no reset skill applies
  kResetLimit,       // another reset is needed but the episode's reset budget is exhausted
  kServiceFault,     // a service failed and could not be recovered within the episode
  kStalled,          // the hand held still for the stall kick's threshold in TASK
  kPerturbDone,      // the stall kick reached its target or ran out of steps
};
enum class FailureReason { kNone, kTimeout, kUnrecoverable, kResetBudgetExhausted, kServiceFault };

const char* ModeName(Mode m);
const char* TriggerName(Trigger t);
const char* FailureReasonName(FailureReason r);

struct TransitionRule {
  Mode from;
  Trigger trigger;
  Mode to;
  FailureReason reason;  // set when `to` is kFailure
};

// Every allowed transition; anything else is a FAILED_PRECONDITION.
const std::vector<TransitionRule>& TransitionTable();

// One recorded transition.
struct FsmEvent {
  int sim_step = 0;
  double wall_s = 0;  // seconds since the episode began
  Mode from = Mode::kStart;
  Mode to = Mode::kStart;
  Trigger trigger = Trigger::kBegin;
  std::string object;   // the reset object, when the transition concerns one
  std::string verdict;  // the verdict behind it (option, confidence, rationale), when one caused it
};

class RecoveryFsm {
 public:
  // Applies `trigger`. FAILED_PRECONDITION when the table has no rule for (mode, trigger); the
  // mode is then unchanged. `object` names the reset target for kOodConfirmed.
  absl::StatusOr<Mode> Fire(Trigger trigger, int sim_step, double wall_s, const std::string& object = "",
                            const std::string& verdict = "");

  Mode mode() const { return mode_; }
  bool terminal() const { return mode_ == Mode::kSuccess || mode_ == Mode::kFailure; }
  FailureReason failure_reason() const { return reason_; }
  // The object whose reset skill is active (or being swapped in); empty otherwise.
  const std::string& reset_object() const { return reset_object_; }
  int resets_started() const { return resets_started_; }
  // Resets that ended because the monitor saw the scene valid again.
  int resets_succeeded() const { return resets_succeeded_; }
  const std::vector<FsmEvent>& events() const { return events_; }

 private:
  Mode mode_ = Mode::kStart;
  FailureReason reason_ = FailureReason::kNone;
  std::string reset_object_;
  int resets_started_ = 0;
  int resets_succeeded_ = 0;
  std::vector<FsmEvent> events_;
};

}  // namespace flare::orch
