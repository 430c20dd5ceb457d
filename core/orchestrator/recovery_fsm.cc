#include "core/orchestrator/recovery_fsm.h"

#include "absl/strings/str_cat.h"

namespace flare::orch {

const char* ModeName(Mode m) {
  switch (m) {
    case Mode::kStart: return "START";
    case Mode::kTask: return "TASK";
    case Mode::kSwapToReset: return "SWAP_TO_RESET";
    case Mode::kReset: return "RESET";
    case Mode::kSwapToTask: return "SWAP_TO_TASK";
    case Mode::kPerturb: return "PERTURB";
    case Mode::kSuccess: return "SUCCESS";
    case Mode::kFailure: return "FAILURE";
  }
  return "?";
}

const char* TriggerName(Trigger t) {
  switch (t) {
    case Trigger::kBegin: return "begin";
    case Trigger::kOodConfirmed: return "ood_confirmed";
    case Trigger::kSwapDone: return "swap_done";
    case Trigger::kSceneValid: return "scene_valid";
    case Trigger::kResetBudgetSpent: return "reset_budget_spent";
    case Trigger::kTaskSuccess: return "task_success";
    case Trigger::kHorizon: return "horizon";
    case Trigger::kUnrecoverable: return "unrecoverable";
    case Trigger::kResetLimit: return "reset_limit";
    case Trigger::kServiceFault: return "service_fault";
    case Trigger::kStalled: return "stalled";
    case Trigger::kPerturbDone: return "perturb_done";
  }
  return "?";
}

const char* FailureReasonName(FailureReason r) {
  switch (r) {
    case FailureReason::kNone: return "none";
    case FailureReason::kTimeout: return "timeout";
    case FailureReason::kUnrecoverable: return "unrecoverable";
    case FailureReason::kResetBudgetExhausted: return "reset_budget_exhausted";
    case FailureReason::kServiceFault: return "service_fault";
  }
  return "?";
}

const std::vector<TransitionRule>& TransitionTable() {
  using M = Mode;
  using T = Trigger;
  using R = FailureReason;
  static const std::vector<TransitionRule> table = [] {
    std::vector<TransitionRule> t = {
        {M::kStart, T::kBegin, M::kTask, R::kNone},
        {M::kTask, T::kOodConfirmed, M::kSwapToReset, R::kNone},
        {M::kSwapToReset, T::kSwapDone, M::kReset, R::kNone},
        {M::kReset, T::kSceneValid, M::kSwapToTask, R::kNone},
        {M::kReset, T::kResetBudgetSpent, M::kSwapToTask, R::kNone},
        {M::kSwapToTask, T::kSwapDone, M::kTask, R::kNone},
        {M::kTask, T::kResetLimit, M::kFailure, R::kResetBudgetExhausted},
        {M::kTask, T::kUnrecoverable, M::kFailure, R::kUnrecoverable},
        {M::kReset, T::kUnrecoverable, M::kFailure, R::kUnrecoverable},
        {M::kTask, T::kStalled, M::kPerturb, R::kNone},
        {M::kPerturb, T::kPerturbDone, M::kTask, R::kNone},
    };
    // Success and the horizon end the episode from every running mode (a reset can finish the
    // task by accident; the horizon is wall-to-wall), and so does a service fault.
    for (M m : {M::kTask, M::kSwapToReset, M::kReset, M::kSwapToTask, M::kPerturb}) {
      t.push_back({m, T::kTaskSuccess, M::kSuccess, R::kNone});
      t.push_back({m, T::kHorizon, M::kFailure, R::kTimeout});
      t.push_back({m, T::kServiceFault, M::kFailure, R::kServiceFault});
    }
    t.push_back({M::kStart, T::kServiceFault, M::kFailure, R::kServiceFault});
    return t;
  }();
  return table;
}

absl::StatusOr<Mode> RecoveryFsm::Fire(Trigger trigger, int sim_step, double wall_s, const std::string& object,
                                       const std::string& verdict) {
  const TransitionRule* rule = nullptr;
  for (const TransitionRule& r : TransitionTable()) {
    if (r.from == mode_ && r.trigger == trigger) {
      rule = &r;
      break;
    }
  }
  if (rule == nullptr) {
    return absl::FailedPreconditionError(
        absl::StrCat("no transition from ", ModeName(mode_), " on ", TriggerName(trigger)));
  }
  if (trigger == Trigger::kOodConfirmed && object.empty()) {
    return absl::InvalidArgumentError("ood_confirmed needs the object to reset");
  }
  FsmEvent e;
  e.sim_step = sim_step;
  e.wall_s = wall_s;
  e.from = mode_;
  e.to = rule->to;
  e.trigger = trigger;
  e.verdict = verdict;
  if (trigger == Trigger::kOodConfirmed) {
    reset_object_ = object;
    ++resets_started_;
  }
  e.object = object.empty() ? reset_object_ : object;
  if (trigger == Trigger::kSceneValid) ++resets_succeeded_;
  if (rule->to == Mode::kTask) reset_object_.clear();
  if (rule->to == Mode::kFailure) reason_ = rule->reason;
  mode_ = rule->to;
  events_.push_back(std::move(e));
  return mode_;
}

}  // namespace flare::orch
