// The oracle on constructed scenes of every task: real Envs, broken by InjectFault or by writing
// object poses and the lid hinge into the flat state, judged from Env::OodPredicates.
#include "core/arbiter/oracle.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>
#include <vector>
#include <map>
#include <memory>

#include "core/arbiter/arbiter.h"
#include "core/sim/env.h"
#include "core/sim/model_builder.h"

namespace flare::arbiter {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::UnorderedElementsAre;

class OracleTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    auto catalog = TaskCatalog::Load();
    ASSERT_TRUE(catalog.ok()) << catalog.status();
    catalog_ = new std::shared_ptr<const TaskCatalog>(*catalog);
  }
  static void TearDownTestSuite() {
    delete catalog_;
    delete envs_;
  }

  const TaskCatalog::Entry& Entry(const std::string& task) {
    auto e = (*catalog_)->Find(task);
    EXPECT_TRUE(e.ok()) << e.status();
    return **e;
  }
  // One Env per task for the whole suite (building a model takes seconds on a loaded machine);
  // every use starts from a fresh Reset.
  sim::Env* MakeEnv(const std::string& task, uint64_t seed = 3) {
    if (envs_ == nullptr) envs_ = new std::map<std::string, std::unique_ptr<sim::Env>>();
    auto& slot = (*envs_)[task];
    if (slot == nullptr) {
      auto env = sim::Env::Create(Entry(task).spec);
      EXPECT_TRUE(env.ok()) << env.status();
      slot = *std::move(env);
    }
    EXPECT_TRUE(slot->Reset(seed).ok());
    return slot.get();
  }
  // Writes an object's free-joint pose into the flat state (found by its current position).
  static void SetObjectPose(sim::Env& env, const std::string& object, const Pose& X) {
    std::vector<double> flat = env.GetFlatState();
    const Pose now = env.ObjectPose_W(object);
    for (int i = 1; i + 6 < 1 + env.nq(); ++i) {
      if (flat[i] == now.p.x() && flat[i + 1] == now.p.y() && flat[i + 2] == now.p.z()) {
        flat[i] = X.p.x();
        flat[i + 1] = X.p.y();
        flat[i + 2] = X.p.z();
        const Eigen::Quaterniond q = X.q.normalized();
        flat[i + 3] = q.w();
        flat[i + 4] = q.x();
        flat[i + 5] = q.y();
        flat[i + 6] = q.z();
        ASSERT_TRUE(env.SetFlatState(flat).ok());
        ASSERT_LT((env.ObjectPose_W(object).p - X.p).norm(), 1e-9);
        return;
      }
    }
    FAIL() << "no free joint of " << object << " found in the flat state";
  }
  static void SetLidAngle(sim::Env& env, double angle_rad) {
    std::vector<double> flat = env.GetFlatState();
    const double now = env.LidAngle_rad();
    for (int i = 1; i < 1 + env.nq(); ++i) {
      if (flat[i] == now) {
        flat[i] = angle_rad;
        ASSERT_TRUE(env.SetFlatState(flat).ok());
        if (std::abs(env.LidAngle_rad() - angle_rad) < 1e-12) return;
        flat[i] = now;
      }
    }
    FAIL() << "lid hinge not found in the flat state";
  }
  static Pose Tilted(const Pose& X, double angle_rad, double lift_m) {
    Pose out = X;
    out.q = (Eigen::Quaterniond(Eigen::AngleAxisd(angle_rad, Eigen::Vector3d::UnitX())) * X.q).normalized();
    out.p.z() += lift_m;
    return out;
  }

  static std::shared_ptr<const TaskCatalog>* catalog_;
  static std::map<std::string, std::unique_ptr<sim::Env>>* envs_;
};
std::shared_ptr<const TaskCatalog>* OracleTest::catalog_ = nullptr;
std::map<std::string, std::unique_ptr<sim::Env>>* OracleTest::envs_ = nullptr;

// Building a task's model takes seconds on a loaded 2-core machine and ctest runs every test in its
// own process, so each task kind's constructed scenes share one test (and one Env), one scene per
// SCOPED_TRACE, each starting from a fresh Reset.

void ExpectValidStart(const OracleTask& oracle, const sim::Env& env) {
  const Verdict v = oracle.VerdictFromEnv(env);
  EXPECT_TRUE(v.scene_valid) << v.rationale;
  EXPECT_EQ(v.option, "A");
  EXPECT_EQ(v.backend, "oracle");
  EXPECT_TRUE(v.from_privileged_state);
  EXPECT_THAT(v.rationale, HasSubstr("oracle (privileged state)"));
}

TEST_F(OracleTest, CoffeeScenes) {
  const OracleTask& oracle = Entry("coffee_d0").oracle;
  {
    SCOPED_TRACE("a fresh scene is valid");
    ExpectValidStart(oracle, *MakeEnv("coffee_d0"));
  }
  {
    SCOPED_TRACE("a toppled pod calls for the pod reset");
    auto* env = MakeEnv("coffee_d0");
    ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "coffee_pod", 0.1, 7}).ok());
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_FALSE(v.scene_valid);
    EXPECT_EQ(v.reset_skill, "coffee_pod");
    EXPECT_EQ(v.option, "C");  // A valid, B lid, C pod (reset_order)
    EXPECT_THAT(v.rationale, HasSubstr("pod_toppled"));
  }
  {
    SCOPED_TRACE("a lid closed on an unseated pod calls for the lid");
    auto* env = MakeEnv("coffee_d0", 5);
    SetLidAngle(*env, 0.0);
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_EQ(v.reset_skill, "coffee_machine_lid");
    EXPECT_EQ(v.option, "B");
  }
  {
    SCOPED_TRACE("the lid comes before a toppled pod (blocking rule)");
    auto* env = MakeEnv("coffee_d0");
    ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "coffee_pod", 0.1, 2}).ok());
    SetLidAngle(*env, 0.0);
    const OracleTask::Decision d = oracle.Decide(env->OodPredicates());
    EXPECT_EQ(d.reset_object, "coffee_machine_lid");
    EXPECT_THAT(d.error_group, UnorderedElementsAre("coffee_machine_lid", "coffee_pod"));
  }
  {
    SCOPED_TRACE("a recorded state trajectory: the pod topples at step 12 and rests at 16");
    auto* env = MakeEnv("coffee_d0", 9);
    std::vector<int> steps;
    std::vector<std::vector<double>> states;
    for (int t = 0; t < 20; ++t) {
      if (t == 12) ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "coffee_pod", 0.1, 5}).ok());
      steps.push_back(t);
      states.push_back(env->GetState());
      ASSERT_TRUE(env->Step({0, 0, 0, 0, 0, 0, -1}).ok());
    }
    auto a = oracle.AnalyzeStates(*env, 9, steps, states);
    ASSERT_TRUE(a.ok()) << a.status();
    EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
    EXPECT_EQ(a->reset_object, "coffee_pod");
    // Toppled only once at rest (16), but dated from the topple: the pod rolled from 12 to 16.
    EXPECT_EQ(a->failure_timestep, 12);
    EXPECT_EQ(oracle.AnalyzeStates(*env, 9, {0}, {{1.0, 2.0}}).status().code(), absl::StatusCode::kInvalidArgument);
  }
  {
    SCOPED_TRACE("a pod standing far from where the task picks it calls for the pod reset");
    auto* env = MakeEnv("coffee_d0");
    Pose X = env->ObjectPose_W("coffee_pod");
    X.p = Eigen::Vector3d(-0.03, 0.06, X.p.z());  // between its range and the machine, upright
    SetObjectPose(*env, "coffee_pod", X);
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_FALSE(v.scene_valid);
    EXPECT_EQ(v.reset_skill, "coffee_pod");
    EXPECT_THAT(v.rationale, HasSubstr("pod_out_of_range"));
  }
  {
    SCOPED_TRACE("a pod off the table is out of scope");
    auto* env = MakeEnv("coffee_d0");
    Pose X = env->ObjectPose_W("coffee_pod");
    X.p = Eigen::Vector3d(0.0, 0.6, 0.3);  // beside the table
    SetObjectPose(*env, "coffee_pod", X);
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_TRUE(v.undecided);
    EXPECT_TRUE(v.unrecoverable);
    EXPECT_THAT(v.rationale, HasSubstr("pod_off_table"));
    EXPECT_THAT(v.rationale, HasSubstr("no reset skill covers it"));
  }
  {
    // Hand labels of policy failures found pods that fell off the table on their side being sent
    // to the pod skill (docs/arbiter.md, "Hand labels").
    SCOPED_TRACE("a pod lying on its side off the table is out of scope too");
    auto* env = MakeEnv("coffee_d0");
    Pose X = env->ObjectPose_W("coffee_pod");
    X.p = Eigen::Vector3d(0.0, 0.6, 0.3);
    X.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitX()));
    SetObjectPose(*env, "coffee_pod", X);
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_TRUE(v.unrecoverable);
    EXPECT_TRUE(v.reset_skill.empty()) << v.reset_skill;
  }
}

TEST_F(OracleTest, AResetIsDoneWhenItsOwnPredicatesNoLongerHold) {
  const OracleTask& oracle = Entry("coffee_d0").oracle;
  // The lid is open again while another skill's predicate holds (the pod knocked over by it).
  const std::map<std::string, bool> lid_opened = {
      {"lid_closed_on_unseated_pod", false}, {"pod_toppled", true}, {"pod_jammed", false}};
  const Verdict during_lid_reset = oracle.VerdictFromPredicates(lid_opened, 40, "coffee_machine_lid");
  EXPECT_TRUE(during_lid_reset.scene_valid);
  EXPECT_EQ(during_lid_reset.reset_skill, "");
  EXPECT_THAT(during_lid_reset.rationale, HasSubstr("the coffee_machine_lid reset is done (pod_toppled still holds"));
  // Outside a reset the same scene calls for the pod reset, and during the pod's own reset it is not done.
  EXPECT_EQ(oracle.VerdictFromPredicates(lid_opened, 40).reset_skill, "coffee_pod");
  EXPECT_FALSE(oracle.VerdictFromPredicates(lid_opened, 40, "coffee_pod").scene_valid);
  // Open over a pod still jammed in the holder, a break the task recovers from ("recovery":
  // "retry" in configs/prompts/coffee.json): the lid reset is done and the task goes on.
  const std::map<std::string, bool> lid_opened_on_jam = {
      {"lid_closed_on_unseated_pod", false}, {"pod_toppled", false}, {"pod_jammed", true}};
  const Verdict jam = oracle.VerdictFromPredicates(lid_opened_on_jam, 40, "coffee_machine_lid");
  EXPECT_TRUE(jam.scene_valid) << jam.rationale;
  EXPECT_TRUE(oracle.VerdictFromPredicates(lid_opened_on_jam, 40).scene_valid);
  // While the lid's own predicate holds, its reset goes on.
  const std::map<std::string, bool> lid_still_shut = {{"lid_closed_on_unseated_pod", true}, {"pod_jammed", true}};
  EXPECT_EQ(oracle.VerdictFromPredicates(lid_still_shut, 40, "coffee_machine_lid").reset_skill, "coffee_machine_lid");
}

TEST_F(OracleTest, AResetIsNotDoneWhileTheHandHoldsItsObject) {
  const OracleTask& oracle = Entry("coffee_d0").oracle;
  // A toppled pod picked up in its reset: no predicate holds (a held pod is not "toppled").
  const std::map<std::string, bool> pod_lifted = {{"pod_toppled", false}, {"pod_jammed", false}};
  const Verdict held = oracle.VerdictFromPredicates(pod_lifted, 60, "coffee_pod", {"coffee_pod"});
  EXPECT_FALSE(held.scene_valid);
  EXPECT_EQ(held.reset_skill, "coffee_pod");
  EXPECT_THAT(held.rationale, HasSubstr("the hand still holds coffee_pod"));
  // Set down and let go, the reset is done; holding something else does not keep it going.
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_lifted, 90, "coffee_pod").scene_valid);
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_lifted, 90, "coffee_machine_lid", {"coffee_pod"}).scene_valid);
  // Outside a reset a held pod is the task going on.
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_lifted, 90, "", {"coffee_pod"}).scene_valid);
}

TEST_F(OracleTest, APodResetIsNotDoneUntilTheHandIsHome) {
  const OracleTask& oracle = Entry("coffee_d0").oracle;  // the pod skill's hand_home_tol_m: 0.03
  const Pose home = MakeEnv("coffee_d0")->HomeEefPose_W();
  const std::map<std::string, bool> pod_restored = {{"pod_toppled", false}, {"pod_jammed", false}};
  auto moved = [&](const Eigen::Vector3d& d_W, double turn_rad) {
    return Pose{home.p + d_W, Eigen::Quaterniond(Eigen::AngleAxisd(turn_rad, Eigen::Vector3d::UnitZ())) * home.q};
  };
  const Verdict above_pod = oracle.VerdictFromPredicates(pod_restored, 80, "coffee_pod", {}, moved({0, 0.2, -0.05}, 0));
  EXPECT_FALSE(above_pod.scene_valid);
  EXPECT_EQ(above_pod.reset_skill, "coffee_pod");
  EXPECT_FALSE(above_pod.option.empty());
  EXPECT_THAT(above_pod.rationale, HasSubstr("the hand is 0.206 m from home (0.030 m allowed)"));
  // Home but turned 45 degrees: not yet; within 2 cm and 10 degrees: done.
  EXPECT_FALSE(oracle.VerdictFromPredicates(pod_restored, 90, "coffee_pod", {}, moved({0, 0, 0}, M_PI / 4)).scene_valid);
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_restored, 95, "coffee_pod", {}, moved({0.02, 0, 0}, 0.17)).scene_valid);
  // Without the hand's pose the scene decides; the lid's skill has no such rule; nor has the task.
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_restored, 80, "coffee_pod").scene_valid);
  const std::map<std::string, bool> lid_opened = {{"lid_closed_on_unseated_pod", false}};
  EXPECT_TRUE(
      oracle.VerdictFromPredicates(lid_opened, 80, "coffee_machine_lid", {}, moved({0, 0.2, -0.05}, 0)).scene_valid);
  EXPECT_TRUE(oracle.VerdictFromPredicates(pod_restored, 80, "", {}, moved({0, 0.2, -0.05}, 0)).scene_valid);
}

TEST_F(OracleTest, StackThreeScenes) {
  const OracleTask& oracle = Entry("stack_three_d0").oracle;
  {
    SCOPED_TRACE("a fresh scene is valid");
    ExpectValidStart(oracle, *MakeEnv("stack_three_d0"));
  }
  {
    SCOPED_TRACE("a tilted blue cube calls for its reset");
    auto* env = MakeEnv("stack_three_d0");
    SetObjectPose(*env, "cubeC", Tilted(env->ObjectPose_W("cubeC"), 35 * M_PI / 180, 0.01));
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_EQ(v.reset_skill, "cubeC");
    EXPECT_EQ(v.option, "B");
    EXPECT_THAT(v.rationale, HasSubstr("cubeC_tilted"));
  }
  {
    SCOPED_TRACE("a tilted red cube is no reset (only the blue cube has a skill)");
    auto* env = MakeEnv("stack_three_d0", 4);
    SetObjectPose(*env, "cubeA", Tilted(env->ObjectPose_W("cubeA"), 35 * M_PI / 180, 0.01));
    EXPECT_TRUE(oracle.VerdictFromEnv(*env).scene_valid);
  }
}

TEST_F(OracleTest, ThreadingScenes) {
  const OracleTask& oracle = Entry("threading_d0").oracle;
  {
    SCOPED_TRACE("a fresh scene is valid");
    ExpectValidStart(oracle, *MakeEnv("threading_d0"));
  }
  {
    SCOPED_TRACE("a knocked-over tripod");
    auto* env = MakeEnv("threading_d0");
    ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "tripod", 0.1, 1}).ok());
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_EQ(v.reset_skill, "tripod");
    EXPECT_THAT(v.rationale, HasSubstr("tripod_knocked_over"));
  }
  {
    SCOPED_TRACE("a pushed tripod");
    auto* env = MakeEnv("threading_d0");
    ASSERT_TRUE(env->InjectFault({sim::FaultKind::kDisplaceObject, "tripod", 0.1, 1}).ok());
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_EQ(v.reset_skill, "tripod");
    EXPECT_THAT(v.rationale, HasSubstr("tripod_moved"));
  }
}

TEST_F(OracleTest, AssemblyScenes) {
  const OracleTask& oracle = Entry("three_piece_assembly_d1").oracle;
  {
    SCOPED_TRACE("a fresh scene is valid");
    ExpectValidStart(oracle, *MakeEnv("three_piece_assembly_d1"));
  }
  {
    SCOPED_TRACE("a tilted T-shaped block");
    auto* env = MakeEnv("three_piece_assembly_d1", 6);
    SetObjectPose(*env, "piece_1", Tilted(env->ObjectPose_W("piece_1"), 30 * M_PI / 180, 0.02));
    const OracleTask::Decision d = oracle.Decide(env->OodPredicates());
    EXPECT_EQ(d.reset_object, "piece_1");
    EXPECT_THAT(d.true_predicates, ElementsAre("t_block_tilted"));
    EXPECT_THAT(d.error_group, ElementsAre("piece_1", "base"));
  }
  {
    SCOPED_TRACE("a toppled U-shaped block is reset before a tilted T-shaped block");
    auto* env = MakeEnv("three_piece_assembly_d1");
    SetObjectPose(*env, "piece_1", Tilted(env->ObjectPose_W("piece_1"), 30 * M_PI / 180, 0.02));
    ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "piece_2", 0.1, 4}).ok());
    const Verdict v = oracle.VerdictFromEnv(*env);
    EXPECT_EQ(v.reset_skill, "piece_2");
    EXPECT_EQ(v.option, "B");  // reset_order: piece_2, then piece_1
  }
}

TEST_F(OracleTest, StackScenes) {
  const OracleTask& oracle = Entry("stack_d1").oracle;
  auto* env = MakeEnv("stack_d1");
  ExpectValidStart(oracle, *env);
  // Stack has no reset skill: even a toppled cube is left to a retry.
  ASSERT_TRUE(env->InjectFault({sim::FaultKind::kToppleObject, "cubeA", 0.1, 1}).ok());
  EXPECT_TRUE(oracle.VerdictFromEnv(*env).scene_valid);
}

Frame Snapshot(int step, std::map<std::string, bool> predicates, std::map<std::string, int> signals = {},
               std::vector<std::string> moving_objects = {}) {
  Frame f;
  f.step = step;
  f.time_s = step * 0.05;
  f.privileged = PrivilegedSnapshot{};
  f.privileged->ood_predicates = std::move(predicates);
  f.privileged->subtask_signals = std::move(signals);
  f.privileged->moving_objects = std::move(moving_objects);
  return f;
}

// Frames of a coffee_d0 episode, one per step: the pod toppled (at rest) where `toppled` says, and
// moving where `moving` says.
std::vector<Frame> PodFrames(int n, const std::function<bool(int)>& toppled, const std::function<bool(int)>& moving) {
  std::vector<Frame> frames;
  for (int t = 0; t < n; ++t) {
    const std::map<std::string, bool> predicates = {
        {"pod_toppled", toppled(t)}, {"pod_jammed", false}, {"lid_closed_on_unseated_pod", false}};
    std::vector<std::string> moving_objects;
    if (moving(t)) moving_objects.push_back("coffee_pod");
    frames.push_back(Snapshot(t, predicates, {}, moving_objects));
  }
  return frames;
}

TEST_F(OracleTest, AnalysisDatesAToppleFromWhereThePodBeganToFallNotWhereItCameToRest) {
  // Let go at 40, rolling until 58, at rest and toppled from 58 but for a rocking frame at 75.
  auto frames =
      PodFrames(100, [](int t) { return t >= 58 && t != 75; }, [](int t) { return (t >= 40 && t < 58) || t == 75; });
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->failure_timestep, 40);
}

TEST_F(OracleTest, AnalysisRunStopsAtAStillValidFrame) {
  // Moving 40-49, then still and upright at 50, then moving again and toppled from 58.
  auto frames =
      PodFrames(100, [](int t) { return t >= 58; }, [](int t) { return (t >= 40 && t < 50) || (t > 50 && t < 58); });
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->failure_timestep, 51);
}

TEST_F(OracleTest, AnalysisDecidesAtTheLastSettledFrame) {
  // Toppled at rest from 30; in the last two frames the pod rocks (not at rest, so not "toppled").
  auto frames = PodFrames(100, [](int t) { return t >= 30 && t < 98; }, [](int t) { return t >= 98; });
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->failure_timestep, 30);
  EXPECT_THAT(a->failure_description, HasSubstr("to step 97 (the last settled frame)"));
}

TEST_F(OracleTest, AnalysisOfAnEpisodeThatNeverSettlesDecidesAtTheLastFrame) {
  auto frames = PodFrames(10, [](int) { return false; }, [](int) { return true; });
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kRetry);
}

TEST_F(OracleTest, AnalysisTimestepIsTheStartOfTheLastBrokenRun) {
  std::vector<Frame> frames;
  for (int t = 0; t < 100; ++t) {
    // Toppled briefly at 20-24 (recovered), then from 61 to the end.
    const bool toppled = (t >= 20 && t < 25) || t >= 61;
    frames.push_back(Snapshot(t, {{"pod_toppled", toppled}, {"pod_jammed", false}, {"lid_closed_on_unseated_pod", false}}));
  }
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->failure_timestep, 61);
  EXPECT_EQ(a->backend, "oracle");
  EXPECT_TRUE(a->from_privileged_state);
  EXPECT_THAT(a->failure_description, HasSubstr("oracle (privileged state)"));
}

TEST_F(OracleTest, AnalysisRetryTakesTheLastDroppedSubtaskSignal) {
  std::vector<Frame> frames;
  for (int t = 0; t < 80; ++t) {
    const int grasp = (t >= 10 && t < 30) || (t >= 40 && t < 55) ? 1 : 0;
    frames.push_back(Snapshot(t, {{"pod_toppled", false}}, {{"grasp", grasp}}));
  }
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kRetry);
  EXPECT_EQ(a->failure_timestep, 55);
  EXPECT_EQ(a->reset_object, "");
}

TEST_F(OracleTest, AnalysisWithoutPrivilegedStateIsRejected) {
  std::vector<Frame> frames(3);
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(a.status().message(), HasSubstr("needs privileged state"));
}

TEST_F(OracleTest, AnalysisOfAnUncoveredBreakIsUndecided) {
  std::vector<Frame> frames = {Snapshot(0, {{"pod_off_table", false}}), Snapshot(1, {{"pod_off_table", true}})};
  auto a = Entry("coffee_d0").oracle.Analyze(frames);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kUndecided);
  EXPECT_THAT(a->undecided_reason, HasSubstr("pod_off_table"));
}

// coffee_d0 with pod_jammed marked as a break the task's policy recovers from ("recovery":
// "retry", as the shipped config has it), the pod skill listing only pod_toppled or both.
absl::StatusOr<OracleTask> JammedIsRetry(const TaskCatalog::Entry& entry, bool pod_skill_lists_it) {
  sim::TaskSpec spec = entry.spec;
  for (auto& skill : spec.reset_skills) {
    if (skill.object != "coffee_pod") continue;
    skill.ood_predicates = {"pod_toppled"};
    if (pod_skill_lists_it) skill.ood_predicates.push_back("pod_jammed");
  }
  PromptConfig config = entry.prompts;
  config.predicates.at("pod_jammed").task_recovers = true;
  return OracleTask::Create(spec, config);
}

TEST_F(OracleTest, ABreakTheTaskRecoversFromLetsTheTaskGoOn) {
  auto oracle = JammedIsRetry(Entry("coffee_d0"), false);
  ASSERT_TRUE(oracle.ok()) << oracle.status();
  const std::map<std::string, bool> jammed = {{"pod_jammed", true}, {"pod_toppled", false}};
  const Verdict v = oracle->VerdictFromPredicates(jammed, 40, "", {}, std::nullopt);
  EXPECT_TRUE(v.scene_valid) << v.rationale;
  EXPECT_FALSE(v.unrecoverable);
  auto a = oracle->Analyze({Snapshot(0, {{"pod_jammed", false}}), Snapshot(1, jammed)});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kRetry);
  // Another break still calls its skill.
  EXPECT_EQ(oracle->VerdictFromPredicates({{"pod_jammed", true}, {"pod_toppled", true}}, 40, "", {}, std::nullopt)
                .reset_skill,
            "coffee_pod");
}

TEST_F(OracleTest, ASkillMayNotListABreakTheTaskRecoversFrom) {
  auto oracle = JammedIsRetry(Entry("coffee_d0"), true);
  EXPECT_EQ(oracle.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(oracle.status().message(), HasSubstr("\"pod_jammed\" of coffee_d0 has \"recovery\": \"retry\" and is listed by the coffee_pod reset skill"));
}

TEST_F(OracleTest, OracleAnalystNeedsAKnownTask) {
  auto analyst = CreateOracleAnalyst(*catalog_);
  Episode e;
  e.task.task_id = "juggling_d0";
  e.frames = {Snapshot(0, {})};
  auto a = analyst->Analyze(e, {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(a.status().message(), HasSubstr("unknown task \"juggling_d0\""));
}

}  // namespace
}  // namespace flare::arbiter
