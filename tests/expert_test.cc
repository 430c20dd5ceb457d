// The scripted experts solve each task on a few fixed seeds. Their success rates over 100 seeds
// are measured by `flare demos --all --n 100` (docs/experts.md), not here.
#include "core/sim/expert.h"

#include "core/sim/still.h"

#include <gtest/gtest.h>

namespace flare::sim {
namespace {

class ExpertTest : public ::testing::TestWithParam<const char*> {};

TEST_P(ExpertTest, SolvesMostOfTheFirstSeeds) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), GetParam());
  ASSERT_TRUE(spec.ok()) << spec.status();
  auto env = Env::Create(*spec);
  ASSERT_TRUE(env.ok()) << env.status();
  int successes = 0;
  const int n = 4;
  for (int seed = 0; seed < n; ++seed) {
    ASSERT_TRUE((*env)->Reset(seed).ok());
    auto expert = ScriptedExpert::Create(*spec, seed);
    ASSERT_TRUE(expert.ok());
    auto ep = RunExpertEpisode(**env, **expert);
    ASSERT_TRUE(ep.ok()) << ep.status();
    successes += ep->success;
    if (ep->success) EXPECT_TRUE((*env)->Success());
  }
  EXPECT_GE(successes, n - 1) << GetParam() << ": " << successes << "/" << n;
}

// The model's contact and constraint room (BuildModel's nconmax / njmax per task kind) holds a
// whole expert demo: MuJoCo drops what does not fit, silently but for its warning counter.
TEST_P(ExpertTest, ADemoNeverRunsOutOfContactRoom) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), GetParam());
  ASSERT_TRUE(spec.ok()) << spec.status();
  auto env = Env::Create(*spec);
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(1).ok());
  auto expert = ScriptedExpert::Create(*spec, 1);
  ASSERT_TRUE(expert.ok());
  ASSERT_TRUE(RunExpertEpisode(**env, **expert).ok());
  EXPECT_EQ((*env)->PhysicsOverflows(), 0) << GetParam();
}

TEST_P(ExpertTest, IsDeterministicForASeed) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), GetParam());
  auto env = Env::Create(*spec);
  ASSERT_TRUE(env.ok());
  std::vector<std::vector<double>> runs;
  for (int rep = 0; rep < 2; ++rep) {
    ASSERT_TRUE((*env)->Reset(9).ok());
    auto expert = ScriptedExpert::Create(*spec, 9);
    for (int t = 0; t < 40; ++t) ASSERT_TRUE((*env)->Step((*expert)->Act(**env)).ok());
    runs.push_back((*env)->GetState());
  }
  EXPECT_EQ(runs[0], runs[1]);
}

TEST(ExpertStyleTest, DifferentSeedsGiveDifferentDemos) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), "stack_d0");
  auto env = Env::Create(*spec);
  ASSERT_TRUE(env.ok());
  // Same scene, two expert seeds: the trajectories must differ (per-episode variation).
  std::vector<Pose> eef;
  for (uint64_t expert_seed : {1, 2}) {
    ASSERT_TRUE((*env)->Reset(1).ok());
    auto expert = ScriptedExpert::Create(*spec, expert_seed);
    for (int t = 0; t < 25; ++t) ASSERT_TRUE((*env)->Step((*expert)->Act(**env)).ok());
    eef.push_back((*env)->EefPose_W());
  }
  EXPECT_GT((eef[0].p - eef[1].p).norm(), 1e-3);
}

INSTANTIATE_TEST_SUITE_P(AllTasks, ExpertTest,
                         ::testing::Values("stack_d0", "stack_d1", "stack_three_d0", "stack_three_d1", "coffee_d0",
                                           "coffee_d1", "threading_d0", "three_piece_assembly_d0",
                                           "three_piece_assembly_d1"));

TEST(ExpertSettleTest, SettlingBeforeReleaseHoldsStillOnTheTargetBeforeEveryLetGo) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), "stack_three_d0");
  ASSERT_TRUE(spec.ok()) << spec.status();
  for (bool settle : {false, true}) {
    spec->expert_settle_before_release = settle;
    auto env = Env::Create(*spec);
    ASSERT_TRUE(env.ok()) << env.status();
    ASSERT_TRUE((*env)->Reset(2).ok());
    auto expert = ScriptedExpert::Create(*spec, 2);
    ASSERT_TRUE(expert.ok());
    // The held-still count at each close-to-open switch of the gripper command.
    std::vector<int> still_at_release;
    double last_gripper = -1;
    auto ep = RunExpertEpisode(**env, **expert, [&](const Observation& obs, const Action& a, const StepResult&) {
      if (last_gripper > 0 && a[6] < 0) still_at_release.push_back(static_cast<int>(obs.low_dim.at(kStillStepsKey)[0]));
      last_gripper = a[6];
    });
    ASSERT_TRUE(ep.ok()) << ep.status();
    EXPECT_TRUE(ep->success) << "settle " << settle;
    ASSERT_EQ(still_at_release.size(), 2u) << "settle " << settle;
    for (int n : still_at_release) {
      if (settle) {
        EXPECT_GE(n, 3) << "the hand holds still for the pause (3-6 steps) before it lets go";
      } else {
        EXPECT_LT(n, 3) << "without settling the expert lets go while it presses down";
      }
    }
  }
}

}  // namespace
}  // namespace flare::sim
