// The closed-loop episode runner against the in-process simulator with test doubles for the
// policy and the monitor.
#include "core/orchestrator/episode.h"

#include <gtest/gtest.h>

#include "core/orchestrator/inprocess.h"
#include "core/sim/task_spec.h"
#include "tests/orchestrator_fakes.h"

namespace flare::orch {
namespace {

using testing::DyingSim;
using testing::ExpertPolicy;
using testing::ScriptedMonitor;
using testing::Verdict;
using K = MonitorVerdict::Kind;

sim::TaskSpec Task(const std::string& id) { return *sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), id); }

EpisodeSpec Spec(const std::string& task, Method m) {
  EpisodeSpec s;
  s.task_id = task;
  s.method = m;
  s.seed = 3;
  s.task_adapter_id = task + "_retry";
  s.reset_adapter_ids = {{"cubeA", "reset_cubeA"}};
  return s;
}

RunnerOptions Lockstep() {
  RunnerOptions o;
  o.monitor_timing = MonitorTiming::kLockstep;
  o.monitor_timeout_s = 120;  // lockstep waits for every verdict, however loaded the machine is
  o.monitor_every_steps = 5;
  o.confirm_verdicts = 2;
  return o;
}

TEST(EpisodeTest, ExpertPolicyReachesSuccessWithoutMonitor) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  absl::StatusOr<EpisodeOutcome> out = RunEpisode(Spec("stack_d0", Method::kRetry), Task("stack_d0"), sim, policy,
                                                  nullptr, RunnerOptions{});
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_TRUE(out->success);
  EXPECT_EQ(out->failure_reason, FailureReason::kNone);
  ASSERT_EQ(out->events.size(), 2u);
  EXPECT_EQ(out->events[0].to, Mode::kTask);
  EXPECT_EQ(out->events[1].to, Mode::kSuccess);
  EXPECT_EQ(out->events[1].sim_step, out->steps);
  EXPECT_EQ(out->resets_started, 0);
  EXPECT_EQ(static_cast<int>(out->control_step_ms.size()), out->steps);
}

TEST(EpisodeTest, ConfirmedVerdictSwapsToTheResetAdapterAndBack) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  // Frames 0..: continue, reset cubeA x2 (confirmed at the third frame), then valid x2.
  ScriptedMonitor monitor({Verdict(K::kContinue), Verdict(K::kReset, "cubeA"), Verdict(K::kReset, "cubeA"),
                           Verdict(K::kSceneValid), Verdict(K::kSceneValid), Verdict(K::kContinue)});
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, Lockstep());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->resets_started, 1);
  EXPECT_EQ(out->resets_succeeded, 1);
  EXPECT_EQ(out->adapter_swaps, 2);
  // The verdict of the frame at step 10 confirms; the reset adapter acts from step 10 until the
  // second "valid" verdict (frame at step 20).
  ASSERT_GE(out->events.size(), 5u);
  EXPECT_EQ(out->events[1].trigger, Trigger::kOodConfirmed);
  EXPECT_EQ(out->events[1].sim_step, 10);
  EXPECT_EQ(out->events[1].object, "cubeA");
  EXPECT_EQ(out->events[2].to, Mode::kReset);
  EXPECT_EQ(out->events[3].trigger, Trigger::kSceneValid);
  EXPECT_EQ(out->events[3].sim_step, 20);
  EXPECT_EQ(out->events[4].to, Mode::kTask);
  ASSERT_GT(policy.adapters.size(), 21u);
  EXPECT_EQ(policy.adapters[9], "stack_d0_retry");
  EXPECT_EQ(policy.adapters[10], "reset_cubeA");
  EXPECT_EQ(policy.adapters[19], "reset_cubeA");
  EXPECT_EQ(policy.adapters[20], "stack_d0_retry");
  // The monitor was asked "is the scene valid" while the reset ran.
  EXPECT_FALSE(monitor.resetting_seen[2]);
  EXPECT_TRUE(monitor.resetting_seen[3]);
}

TEST(EpisodeTest, OracleMethodsWaitForEachVerdictByDefault) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  // Slow verdicts: were control not to wait, they would count steps after their frames.
  ScriptedMonitor monitor({Verdict(K::kContinue), Verdict(K::kReset, "cubeA"), Verdict(K::kReset, "cubeA"),
                           Verdict(K::kSceneValid), Verdict(K::kSceneValid), Verdict(K::kContinue)},
                          /*delay_s=*/0.02);
  RunnerOptions o;  // monitor_timing: auto
  o.monitor_timeout_s = 120;
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kOracle), Task("stack_d0"), sim, policy, &monitor, o);
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_GE(out->events.size(), 4u);
  EXPECT_EQ(out->events[1].trigger, Trigger::kOodConfirmed);
  EXPECT_EQ(out->events[1].sim_step, 10);
  EXPECT_EQ(out->events[3].trigger, Trigger::kSceneValid);
  EXPECT_EQ(out->events[3].sim_step, 20);
}

TEST(EpisodeTest, MllmMethodsCountAVerdictFromTheStepItArrivesAtByDefault) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  // Each verdict takes 0.2 s: the two that confirm a reset come back 0.4 s or more into the
  // episode, many control steps after the frame at step 10 that lockstep would have used.
  ScriptedMonitor monitor({Verdict(K::kReset, "cubeA"), Verdict(K::kReset, "cubeA"), Verdict(K::kContinue)},
                          /*delay_s=*/0.2);
  RunnerOptions o;  // monitor_timing: auto
  o.monitor_timeout_s = 120;
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, o);
  ASSERT_TRUE(out.ok()) << out.status();
  for (const FsmEvent& e : out->events) {
    if (e.trigger == Trigger::kOodConfirmed) EXPECT_GT(e.sim_step, 10);
  }
  // Control did not wait: far fewer verdicts than frames.
  EXPECT_LT(out->monitor_ms.size(), static_cast<size_t>(out->steps / o.monitor_every_steps));
}

TEST(EpisodeTest, MonitorTimingNamesRoundTripAndUnknownOnesAreRejected) {
  for (MonitorTiming t : {MonitorTiming::kAuto, MonitorTiming::kLockstep, MonitorTiming::kAsync}) {
    absl::StatusOr<MonitorTiming> back = ParseMonitorTiming(MonitorTimingName(t));
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, t);
  }
  EXPECT_EQ(ParseMonitorTiming("sync").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(MonitorWaitsForVerdicts(MonitorTiming::kAuto, Method::kOracleResetOnly));
  EXPECT_FALSE(MonitorWaitsForVerdicts(MonitorTiming::kAuto, Method::kResetOnly));
  EXPECT_TRUE(MonitorWaitsForVerdicts(MonitorTiming::kLockstep, Method::kFlare));
  EXPECT_FALSE(MonitorWaitsForVerdicts(MonitorTiming::kAsync, Method::kOracle));
}

TEST(EpisodeTest, ASingleVerdictDoesNotTriggerAReset) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  ScriptedMonitor monitor({Verdict(K::kReset, "cubeA"), Verdict(K::kContinue), Verdict(K::kReset, "cubeA"),
                           Verdict(K::kContinue)});
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, Lockstep());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->resets_started, 0);
  EXPECT_TRUE(out->success);
}

TEST(EpisodeTest, ResetBudgetReturnsToTaskThenTheResetLimitEndsTheEpisode) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  ScriptedMonitor monitor({Verdict(K::kReset, "cubeA")});  // forever OOD
  RunnerOptions o = Lockstep();
  o.reset_budget_steps = 12;
  o.max_resets = 2;
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, o);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_FALSE(out->success);
  EXPECT_EQ(out->failure_reason, FailureReason::kResetBudgetExhausted);
  EXPECT_EQ(out->resets_started, 2);
  EXPECT_EQ(out->resets_succeeded, 0);
  int budget_spent = 0;
  for (const FsmEvent& e : out->events) budget_spent += e.trigger == Trigger::kResetBudgetSpent;
  EXPECT_EQ(budget_spent, 2);
}

TEST(EpisodeTest, AVerdictForAnObjectWithoutSkillIsIgnored) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  ScriptedMonitor monitor({Verdict(K::kReset, "table")});
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, Lockstep());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->resets_started, 0);
  EXPECT_TRUE(out->success);
}

TEST(EpisodeTest, UnrecoverableVerdictEndsTheEpisode) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  ScriptedMonitor monitor({Verdict(K::kUnrecoverable)});
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, Lockstep());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->failure_reason, FailureReason::kUnrecoverable);
  EXPECT_EQ(out->steps, 5);  // frames at 0 and 5 confirm it before step 5 acts
}

TEST(EpisodeTest, MethodsWithoutMonitorIgnoreOne) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  ScriptedMonitor monitor({Verdict(K::kUnrecoverable)});
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kBase), Task("stack_d0"), sim, policy, &monitor, Lockstep());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_TRUE(out->success);
  EXPECT_TRUE(monitor.resetting_seen.empty());
}

TEST(EpisodeTest, AHangingMonitorNeverStallsControl) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  testing::HangingMonitor monitor;  // answers nothing until the episode is over
  RunnerOptions o;
  o.monitor_timeout_s = 0.05;
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kFlare), Task("stack_d0"), sim, policy, &monitor, o);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_TRUE(out->success);  // the task went on without verdicts
  EXPECT_TRUE(out->monitor_unavailable);
  EXPECT_TRUE(out->monitor_ms.empty());
  // One frame stayed in flight the whole episode and newer frames replaced the one waiting behind
  // it; at most that waiting frame is judged once the episode ends and the hang is released.
  EXPECT_GE(monitor.calls, 1);
  EXPECT_LE(monitor.calls, 2);
}

TEST(EpisodeTest, ASimThatDiesEndsTheRunWithItsStatus) {
  DyingSim sim(std::make_unique<InProcessSim>(sim::DefaultTaskConfigDir()), 20);
  ExpertPolicy policy(sim.inner());
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kRetry), Task("stack_d0"), sim, policy, nullptr, RunnerOptions{});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kUnavailable);
}

TEST(EpisodeTest, APolicyErrorEndsTheRunWithItsStatus) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  testing::FailingPolicy policy(absl::NotFoundError("adapter 'x' is not loaded"));
  absl::StatusOr<EpisodeOutcome> out =
      RunEpisode(Spec("stack_d0", Method::kRetry), Task("stack_d0"), sim, policy, nullptr, RunnerOptions{});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kNotFound);
}

TEST(EpisodeTest, ScheduledFaultsArriveAtTheirStep) {
  DyingSim sim(std::make_unique<InProcessSim>(sim::DefaultTaskConfigDir()), -1);
  ExpertPolicy policy(sim.inner());
  EpisodeSpec spec = Spec("stack_d0", Method::kRetry);
  ScheduledFault f;
  f.step = 30;
  f.fault.kind = sim::FaultKind::kPushArm;
  f.fault.magnitude = 0.1;
  spec.faults = {f};
  absl::StatusOr<EpisodeOutcome> out = RunEpisode(spec, Task("stack_d0"), sim, policy, nullptr, RunnerOptions{});
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_EQ(sim.faults.size(), 1u);
  EXPECT_EQ(sim.faults[0], 30);
}

TEST(EpisodeTest, HorizonEndsWithTimeout) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  EpisodeSpec spec = Spec("stack_d0", Method::kRetry);
  spec.horizon_steps = 7;
  absl::StatusOr<EpisodeOutcome> out = RunEpisode(spec, Task("stack_d0"), sim, policy, nullptr, RunnerOptions{});
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->failure_reason, FailureReason::kTimeout);
  EXPECT_EQ(out->steps, 7);
}

// Holds the hand still with the gripper open, one action per query; counts its queries.
class HoldingPolicy : public PolicyLink {
 public:
  absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery&) override {
    ++queries;
    return std::vector<sim::Action>{{0, 0, 0, 0, 0, 0, -1}};
  }
  int queries = 0;
};

TEST(EpisodeTest, AHandHeldStillIsKickedThroughPerturbAndThePolicyPlansAgain) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  HoldingPolicy policy;
  EpisodeSpec spec = Spec("stack_d0", Method::kRetry);
  spec.horizon_steps = 200;
  RunnerOptions o;
  o.stall_kick.still_steps = 30;
  o.stall_kick.max_kicks = 2;
  absl::StatusOr<EpisodeOutcome> out = RunEpisode(spec, Task("stack_d0"), sim, policy, nullptr, o);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->stall_kicks, 2);
  std::vector<const FsmEvent*> kicks, returns;
  for (const FsmEvent& e : out->events) {
    if (e.trigger == Trigger::kStalled) kicks.push_back(&e);
    if (e.trigger == Trigger::kPerturbDone) returns.push_back(&e);
  }
  ASSERT_EQ(kicks.size(), 2u);
  ASSERT_EQ(returns.size(), 2u);
  EXPECT_EQ(kicks[0]->to, Mode::kPerturb);
  EXPECT_EQ(returns[0]->to, Mode::kTask);
  // The hand settles still for 30 steps after the reset and after the first kick; each kick
  // takes a few steps (8 cm at the OSC's pace) and no more than its budget.
  EXPECT_GE(kicks[0]->sim_step, 30);
  EXPECT_GT(returns[0]->sim_step - kicks[0]->sim_step, 2);
  EXPECT_LE(returns[0]->sim_step - kicks[0]->sim_step, o.stall_kick.max_steps);
  EXPECT_GE(kicks[1]->sim_step - returns[0]->sim_step, 30);
  // The policy was not asked for actions while the kick drove the hand.
  const int kick_steps = (returns[0]->sim_step - kicks[0]->sim_step) + (returns[1]->sim_step - kicks[1]->sim_step);
  EXPECT_EQ(policy.queries, out->steps - kick_steps);
  EXPECT_EQ(out->failure_reason, FailureReason::kTimeout);
}

TEST(EpisodeTest, WithoutAStallKickAHandHeldStillIsLeftAlone) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  HoldingPolicy policy;
  EpisodeSpec spec = Spec("stack_d0", Method::kRetry);
  spec.horizon_steps = 100;
  absl::StatusOr<EpisodeOutcome> out = RunEpisode(spec, Task("stack_d0"), sim, policy, nullptr, RunnerOptions{});
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->stall_kicks, 0);
  EXPECT_EQ(policy.queries, 100);
}

TEST(EpisodeTest, ABadStallKickIsRejected) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  HoldingPolicy policy;
  RunnerOptions o;
  o.stall_kick.still_steps = 30;
  o.stall_kick.distance_m = 2.0;
  const absl::Status s = RunEpisode(Spec("stack_d0", Method::kRetry), Task("stack_d0"), sim, policy, nullptr, o).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("distance_m"), std::string::npos);
}

TEST(EpisodeTest, BadRunnerOptionsAreRejected) {
  InProcessSim sim(sim::DefaultTaskConfigDir());
  ExpertPolicy policy(&sim);
  RunnerOptions o;
  o.replan_every_steps = 0;
  EXPECT_EQ(RunEpisode(Spec("stack_d0", Method::kRetry), Task("stack_d0"), sim, policy, nullptr, o).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::orch
