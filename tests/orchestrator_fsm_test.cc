// The recovery state machine's transition table, row by row, and what it records.
#include "core/orchestrator/recovery_fsm.h"

#include <gtest/gtest.h>

#include <vector>

namespace flare::orch {
namespace {

struct Case {
  std::vector<Trigger> path;  // fired in order from START (after kBegin)
  Mode final_mode;
  FailureReason reason;
  int resets_started;
  int resets_succeeded;
};

class FsmPathTest : public ::testing::TestWithParam<Case> {};

TEST_P(FsmPathTest, EndsWhereTheTableSays) {
  const Case& c = GetParam();
  RecoveryFsm fsm;
  ASSERT_TRUE(fsm.Fire(Trigger::kBegin, 0, 0).ok());
  int step = 1;
  for (Trigger t : c.path) {
    absl::StatusOr<Mode> m = fsm.Fire(t, step++, 0.1, t == Trigger::kOodConfirmed ? "coffee_pod" : "", "v");
    ASSERT_TRUE(m.ok()) << TriggerName(t) << ": " << m.status();
  }
  EXPECT_EQ(fsm.mode(), c.final_mode);
  EXPECT_EQ(fsm.failure_reason(), c.reason);
  EXPECT_EQ(fsm.resets_started(), c.resets_started);
  EXPECT_EQ(fsm.resets_succeeded(), c.resets_succeeded);
  EXPECT_EQ(fsm.events().size(), c.path.size() + 1);
}

using T = Trigger;
INSTANTIATE_TEST_SUITE_P(
    Paths, FsmPathTest,
    ::testing::Values(
        Case{{T::kTaskSuccess}, Mode::kSuccess, FailureReason::kNone, 0, 0},
        Case{{T::kHorizon}, Mode::kFailure, FailureReason::kTimeout, 0, 0},
        Case{{T::kOodConfirmed, T::kSwapDone, T::kSceneValid, T::kSwapDone, T::kTaskSuccess}, Mode::kSuccess,
             FailureReason::kNone, 1, 1},
        Case{{T::kOodConfirmed, T::kSwapDone, T::kResetBudgetSpent, T::kSwapDone, T::kHorizon}, Mode::kFailure,
             FailureReason::kTimeout, 1, 0},
        Case{{T::kOodConfirmed, T::kSwapDone, T::kSceneValid, T::kSwapDone, T::kResetLimit}, Mode::kFailure,
             FailureReason::kResetBudgetExhausted, 1, 1},
        Case{{T::kUnrecoverable}, Mode::kFailure, FailureReason::kUnrecoverable, 0, 0},
        Case{{T::kOodConfirmed, T::kSwapDone, T::kUnrecoverable}, Mode::kFailure, FailureReason::kUnrecoverable, 1, 0},
        Case{{T::kOodConfirmed, T::kSwapDone, T::kTaskSuccess}, Mode::kSuccess, FailureReason::kNone, 1, 0},
        Case{{T::kOodConfirmed, T::kServiceFault}, Mode::kFailure, FailureReason::kServiceFault, 1, 0}));

TEST(FsmTest, RejectsATriggerTheTableLacksAndKeepsTheMode) {
  RecoveryFsm fsm;
  absl::StatusOr<Mode> m = fsm.Fire(Trigger::kSwapDone, 0, 0);
  EXPECT_EQ(m.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(fsm.mode(), Mode::kStart);
  ASSERT_TRUE(fsm.Fire(Trigger::kBegin, 0, 0).ok());
  EXPECT_EQ(fsm.Fire(Trigger::kSceneValid, 1, 0).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(fsm.mode(), Mode::kTask);
  EXPECT_TRUE(fsm.events().size() == 1);
}

TEST(FsmTest, TerminalModesAcceptNothing) {
  RecoveryFsm fsm;
  ASSERT_TRUE(fsm.Fire(Trigger::kBegin, 0, 0).ok());
  ASSERT_TRUE(fsm.Fire(Trigger::kTaskSuccess, 3, 0).ok());
  for (const TransitionRule& r : TransitionTable()) {
    EXPECT_NE(r.from, Mode::kSuccess);
    EXPECT_NE(r.from, Mode::kFailure);
  }
  EXPECT_EQ(fsm.Fire(Trigger::kHorizon, 4, 0).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(fsm.terminal());
}

TEST(FsmTest, OodNeedsAnObjectAndRecordsIt) {
  RecoveryFsm fsm;
  ASSERT_TRUE(fsm.Fire(Trigger::kBegin, 0, 0).ok());
  EXPECT_EQ(fsm.Fire(Trigger::kOodConfirmed, 5, 0).status().code(), absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE(fsm.Fire(Trigger::kOodConfirmed, 5, 0.2, "cube", "reset cube conf=0.9").ok());
  EXPECT_EQ(fsm.reset_object(), "cube");
  ASSERT_TRUE(fsm.Fire(Trigger::kSwapDone, 5, 0.2).ok());
  EXPECT_EQ(fsm.events().back().object, "cube");
  EXPECT_EQ(fsm.events()[1].sim_step, 5);
  EXPECT_EQ(fsm.events()[1].verdict, "reset cube conf=0.9");
  ASSERT_TRUE(fsm.Fire(Trigger::kSceneValid, 9, 0.3).ok());
  ASSERT_TRUE(fsm.Fire(Trigger::kSwapDone, 9, 0.3).ok());
  EXPECT_EQ(fsm.reset_object(), "");
  EXPECT_EQ(fsm.mode(), Mode::kTask);
}

TEST(FsmTest, AStallKickGoesToPerturbAndBackToTaskOnlyFromTask) {
  RecoveryFsm fsm;
  ASSERT_TRUE(fsm.Fire(Trigger::kBegin, 0, 0).ok());
  ASSERT_EQ(*fsm.Fire(Trigger::kStalled, 40, 0.1), Mode::kPerturb);
  EXPECT_EQ(fsm.Fire(Trigger::kOodConfirmed, 41, 0.1, "cube").status().code(), absl::StatusCode::kFailedPrecondition);
  ASSERT_EQ(*fsm.Fire(Trigger::kPerturbDone, 52, 0.2), Mode::kTask);
  EXPECT_EQ(fsm.events().back().trigger, Trigger::kPerturbDone);
  EXPECT_EQ(fsm.resets_started(), 0);
  ASSERT_TRUE(fsm.Fire(Trigger::kOodConfirmed, 60, 0.3, "cube").ok());
  ASSERT_TRUE(fsm.Fire(Trigger::kSwapDone, 60, 0.3).ok());
  EXPECT_EQ(fsm.Fire(Trigger::kStalled, 70, 0.4).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(fsm.mode(), Mode::kReset);
}

TEST(FsmTest, EveryRunningModeEndsOnSuccessHorizonAndServiceFault) {
  for (Mode m : {Mode::kTask, Mode::kSwapToReset, Mode::kReset, Mode::kSwapToTask, Mode::kPerturb}) {
    for (Trigger t : {Trigger::kTaskSuccess, Trigger::kHorizon, Trigger::kServiceFault}) {
      bool found = false;
      for (const TransitionRule& r : TransitionTable()) found |= r.from == m && r.trigger == t;
      EXPECT_TRUE(found) << ModeName(m) << " " << TriggerName(t);
    }
  }
}

}  // namespace
}  // namespace flare::orch
