// Reset pipeline stages 3-5: failure assets (extraction, JSON), failure scenes (placement),
// reset experts and their success conditions, mined-failure files.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "core/data/hdf5_writer.h"
#include "core/reset/demos.h"
#include "core/reset/mining.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/failure_scene.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

sim::TaskSpec Task(const std::string& id) {
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), id);
  EXPECT_TRUE(spec.ok()) << spec.status();
  return *spec;
}

// A directory of this test's own (ctest runs each test in its own process, in parallel).
std::string TestDir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const fs::path dir = fs::path(::testing::TempDir()) /
                       (std::string("reset_test_") + info->test_suite_name() + "_" + info->name() + "_" +
                        std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir.string();
}

constexpr char kPodAsset[] = R"({"flare_failure_asset": 1, "task_id": "coffee_d0", "skill": "coffee_pod",
  "anchor": "coffee_pod",
  "objects": [{"name": "coffee_pod", "p_GO_m": [0, 0, 0.0243], "q_GO_wxyz": [0.7071068, 0.7071068, 0, 0]}]})";

absl::Status ParseError(const std::string& text) { return sim::ParseFailureAsset(text, "a.json").status(); }

// ---- asset JSON ---------------------------------------------------------------------------------

TEST(FailureAssetJson, RoundTripsEveryField) {
  sim::FailureAsset a;
  a.task_id = "coffee_d0";
  a.skill = "coffee_machine_lid";
  a.anchor = "coffee_machine";
  Pose X;
  X.p = Eigen::Vector3d(0.01, 0.1, 0.2);
  X.q = Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()));
  a.objects = {{"coffee_machine", Pose{}}, {"coffee_pod", X}};
  a.joints_rad["coffee_lid_hinge"] = 0.25;
  a.source_json = R"({"episode_id":"e1"})";
  sim::FailureAssetHand hand;
  hand.X_GE.p = Eigen::Vector3d(-0.01, 0.06, 0.26);
  hand.X_GE.q = Eigen::Quaterniond(0, 1, 0, 0);  // pointing down
  hand.gripper_closed = true;
  a.hand = hand;
  Pose X_WG;
  X_WG.p = Eigen::Vector3d(-0.03, 0.07, sim::kTableTop_m);
  X_WG.q = QuatFromYaw(0.4);
  a.X_WG_failure = X_WG;
  auto b = sim::ParseFailureAsset(sim::FailureAssetToJson(a), "rt");
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(b->objects.size(), 2u);
  EXPECT_EQ(b->objects[1].name, "coffee_pod");
  EXPECT_LT((b->objects[1].X_GO.p - X.p).norm(), 1e-12);
  EXPECT_LT(AngleBetween(b->objects[1].X_GO.q, X.q), 1e-9);
  EXPECT_DOUBLE_EQ(b->joints_rad.at("coffee_lid_hinge"), 0.25);
  ASSERT_TRUE(b->hand.has_value());
  EXPECT_LT((b->hand->X_GE.p - hand.X_GE.p).norm(), 1e-12);
  EXPECT_LT(AngleBetween(b->hand->X_GE.q, hand.X_GE.q), 1e-9);
  EXPECT_TRUE(b->hand->gripper_closed);
  ASSERT_TRUE(b->X_WG_failure.has_value());
  EXPECT_LT((b->X_WG_failure->p - X_WG.p).norm(), 1e-12);
  EXPECT_LT(AngleBetween(b->X_WG_failure->q, X_WG.q), 1e-9);
  EXPECT_EQ(sim::FailureAssetToJson(*b), sim::FailureAssetToJson(a));
}

TEST(FailureAssetJson, AFailurePoseOffTheTableTopIsNamed) {
  std::string t = kPodAsset;
  t.insert(t.rfind('}'), R"(, "at_failure": {"p_WG_m": [0.1, 0.2, 0.3], "q_WG_wxyz": [1, 0, 0, 0]})");
  const absl::Status s = ParseError(t);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("field 'at_failure.p_WG_m': must lie on the table top"));
}

TEST(FailureAssetJson, AHandWithoutItsGripperFlagIsNamed) {
  std::string t = kPodAsset;
  t.insert(t.rfind('}'), R"(, "hand": {"p_GE_m": [0, 0, 0.2], "q_GE_wxyz": [0, 1, 0, 0], "gripper_closed": "yes"})");
  const absl::Status s = ParseError(t);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("field 'hand.gripper_closed': must be true or false"));
}

TEST(FailureAssetJson, MissingSkillIsNamed) {
  const absl::Status s = ParseError(R"({"flare_failure_asset": 1, "task_id": "coffee_d0", "anchor": "coffee_pod",
      "objects": [{"name": "coffee_pod", "p_GO_m": [0, 0, 0.02], "q_GO_wxyz": [1, 0, 0, 0]}]})");
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("a.json: field 'skill': missing"));
}

TEST(FailureAssetJson, WrongVersionIsNamed) {
  std::string t = kPodAsset;
  t.replace(t.find("\"flare_failure_asset\": 1"), 24, "\"flare_failure_asset\": 2");
  EXPECT_THAT(ParseError(t).message(), HasSubstr("field 'flare_failure_asset': must be 1"));
}

TEST(FailureAssetJson, NonUnitQuaternionIsNamed) {
  std::string t = kPodAsset;
  t.replace(t.find("[0.7071068, 0.7071068, 0, 0]"), 28, "[1, 1, 0, 0]");
  const absl::Status s = ParseError(t);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("field 'objects[0].q_GO_wxyz': must be a unit quaternion"));
}

TEST(FailureAssetJson, ShortPositionIsNamed) {
  std::string t = kPodAsset;
  t.replace(t.find("[0, 0, 0.0243]"), 14, "[0, 0]");
  EXPECT_THAT(ParseError(t).message(), HasSubstr("field 'objects[0].p_GO_m': expected 3 numbers"));
}

TEST(FailureAssetJson, FirstObjectMustBeTheAnchor) {
  std::string t = kPodAsset;
  t.replace(t.find("\"anchor\": \"coffee_pod\""), 22, "\"anchor\": \"coffee_machine\"");
  EXPECT_THAT(ParseError(t).message(), HasSubstr("field 'objects[0].name': must be the anchor 'coffee_machine'"));
}

TEST(FailureAssetJson, NotJsonIsRejected) {
  EXPECT_THAT(ParseError("{not json").message(), HasSubstr("a.json: not valid JSON"));
}

// ---- reset task specs ---------------------------------------------------------------------------

TEST(ResetTaskSpec, UnknownSkillListsTheTasksSkills) {
  auto s = sim::MakeResetTaskSpec(Task("coffee_d0"), "needle", {});
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.status().message(), HasSubstr("has no reset skill 'needle' (it has: coffee_machine_lid, coffee_pod)"));
}

TEST(ResetTaskSpec, EnvKwargsCarryTheSkillAndAssets) {
  auto asset = sim::ParseFailureAsset(kPodAsset, "pod");
  ASSERT_TRUE(asset.ok());
  auto spec = sim::MakeResetTaskSpec(Task("coffee_d0"), "coffee_pod", {*asset});
  ASSERT_TRUE(spec.ok()) << spec.status();
  auto back = sim::ApplyEnvKwargs(Task("coffee_d0"), sim::EnvKwargsJson(*spec), "src");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->reset_skill, "coffee_pod");
  ASSERT_EQ(back->failure_assets.size(), 1u);
  EXPECT_EQ(sim::FailureAssetToJson(back->failure_assets[0]), sim::FailureAssetToJson(*asset));
  EXPECT_EQ(back->subtasks.size(), 2u);
  EXPECT_EQ(back->subtasks[0].term_signal, "grasp");
  // A task's own env_kwargs leave it a task.
  auto plain = sim::ApplyEnvKwargs(Task("coffee_d0"), R"({"task_id": "coffee_d0"})", "src");
  ASSERT_TRUE(plain.ok());
  EXPECT_TRUE(plain->reset_skill.empty());
}

TEST(ResetTaskSpec, ResetWithoutAssetsIsAFailedPrecondition) {
  auto spec = sim::MakeResetTaskSpec(Task("coffee_d0"), "coffee_pod", {});
  ASSERT_TRUE(spec.ok());
  // Env::Create resets once; a reset skill without assets cannot build a scene.
  auto env = sim::Env::Create(*spec);
  EXPECT_EQ(env.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(env.status().message(), HasSubstr("has no failure assets"));
}

// ---- stage 3: extraction ------------------------------------------------------------------------

// A coffee_d0 scene with the pod toppled by a fault and left to settle.
std::unique_ptr<sim::Env> ToppledPodScene(uint64_t seed) {
  auto env = sim::Env::Create(Task("coffee_d0"));
  EXPECT_TRUE(env.ok());
  EXPECT_TRUE((*env)->Reset(seed).ok());
  EXPECT_TRUE((*env)->InjectFault({sim::FaultKind::kToppleObject, "coffee_pod", 0.1, seed}).ok());
  for (int t = 0; t < 30; ++t) EXPECT_TRUE((*env)->Step({0, 0, 0, 0, 0, 0, -1}).ok());
  return std::move(*env);
}

TEST(Extraction, RestoredStateGivesTheSameAssetBitForBit) {
  auto env = ToppledPodScene(3);
  const std::vector<double> state = env->GetFlatState();
  auto live = sim::ExtractFailureAsset(*env, "coffee_machine_lid", {"coffee_machine", "coffee_pod"});
  ASSERT_TRUE(live.ok()) << live.status();
  ASSERT_TRUE(env->Reset(11).ok());  // somewhere else entirely
  ASSERT_TRUE(env->SetFlatState(state).ok());
  auto restored = sim::ExtractFailureAsset(*env, "coffee_machine_lid", {"coffee_machine", "coffee_pod"});
  ASSERT_TRUE(restored.ok());
  EXPECT_EQ(sim::FailureAssetToJson(*restored), sim::FailureAssetToJson(*live));
  EXPECT_EQ(restored->joints_rad.count("coffee_lid_hinge"), 1u);
  // Where the group stood: on the table top under the anchor.
  ASSERT_TRUE(live->X_WG_failure.has_value());
  const Eigen::Vector3d p_WM = env->ObjectPose_W("coffee_machine").p;
  EXPECT_NEAR(live->X_WG_failure->p.x(), p_WM.x(), 1e-12);
  EXPECT_NEAR(live->X_WG_failure->p.y(), p_WM.y(), 1e-12);
  EXPECT_DOUBLE_EQ(live->X_WG_failure->p.z(), sim::kTableTop_m);
}

// A coffee_d0 scene with the pod standing on the holder's rim, 2.8 cm off its centre (where a
// nudge or a drop near the holder leaves it), settled.
std::unique_ptr<sim::Env> JammedPodScene(uint64_t seed) {
  auto env = sim::Env::Create(Task("coffee_d0"));
  EXPECT_TRUE(env.ok());
  EXPECT_TRUE((*env)->Reset(seed).ok());
  sim::SceneLayout layout;
  for (const auto& n : (*env)->ObjectNames()) layout.X_WO[n] = (*env)->ObjectPose_W(n);
  const Eigen::Vector3d centre = sim::CoffeeHolderCenter_W(layout.X_WO.at("coffee_machine"));
  layout.X_WO["coffee_pod"] = {centre + Eigen::Vector3d(-0.0195, 0.0201, 0.012), Eigen::Quaterniond::Identity()};
  EXPECT_TRUE((*env)->ResetToLayout(seed, layout).ok());
  for (int t = 0; t < 30; ++t) EXPECT_TRUE((*env)->Step({0, 0, 0, 0, 0, 0, -1}).ok());
  return std::move(*env);
}

TEST(Extraction, APodJammedOnTheHolderIsAnchoredByTheMachine) {
  const sim::TaskSpec spec = Task("coffee_d0");
  auto env = JammedPodScene(2);
  ASSERT_TRUE(env->OodPredicates().at("pod_jammed"));
  const std::vector<std::string> group = reset::ErrorGroupBodies(spec, "coffee_pod", {"coffee_pod"}, *env);
  EXPECT_EQ(group, (std::vector<std::string>{"coffee_machine", "coffee_pod"}));
  // A pod lying on the table keeps the lead of its group of one.
  EXPECT_EQ(reset::ErrorGroupBodies(spec, "coffee_pod", {"coffee_pod"}, *ToppledPodScene(3)),
            (std::vector<std::string>{"coffee_pod"}));
  // The pod skill's scenes ("task_range": the anchor where the task puts it) then keep the machine
  // where coffee_d0 puts it and the pod on its rim: the scene is still a jammed pod once settled.
  auto asset = sim::ExtractFailureAsset(*env, "coffee_pod", group);
  ASSERT_TRUE(asset.ok()) << asset.status();
  EXPECT_EQ(asset->anchor, "coffee_machine");
  std::mt19937_64 rng(7);
  auto layout = sim::SampleFailureLayout(spec, sim::BuildModel(spec).objects, *asset, rng);
  ASSERT_TRUE(layout.ok()) << layout.status();
  EXPECT_LT((layout->X_WO.at("coffee_machine").p - env->ObjectPose_W("coffee_machine").p).norm(), 1e-6);
  ASSERT_TRUE(env->ResetToLayout(4, *layout).ok());
  for (int t = 0; t < 30; ++t) ASSERT_TRUE(env->Step({0, 0, 0, 0, 0, 0, -1}).ok());
  EXPECT_TRUE(env->OodPredicates().at("pod_jammed"));
}

TEST(Extraction, AHeldMemberIsRefused) {
  auto env = sim::Env::Create(Task("stack_d0"));
  ASSERT_TRUE(env.ok());
  auto expert = sim::ScriptedExpert::Create((*env)->spec(), 0);
  ASSERT_TRUE(expert.ok());
  for (int t = 0; t < 200 && !(*env)->IsGrasping("cubeA"); ++t) ASSERT_TRUE((*env)->Step((*expert)->Act(**env)).ok());
  ASSERT_TRUE((*env)->IsGrasping("cubeA"));
  auto a = sim::ExtractFailureAsset(**env, "cubeA", {"cubeA"});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(a.status().message(), HasSubstr("'cubeA' is in the gripper"));
}

// ---- stage 4: placement -------------------------------------------------------------------------

sim::FailureAsset MachineAndPodAsset() {
  auto env = ToppledPodScene(5);
  auto a = sim::ExtractFailureAsset(*env, "coffee_machine_lid", {"coffee_machine", "coffee_pod"});
  EXPECT_TRUE(a.ok()) << a.status();
  return *a;
}

// coffee_d0 with the lid's group placed anywhere on the table (its config keeps the machine where
// the task puts it), so that placements differ.
sim::TaskSpec CoffeeWithRandomGroupPlacement() {
  sim::TaskSpec spec = Task("coffee_d0");
  for (auto& skill : spec.reset_skills) skill.group_placement = "random";
  return spec;
}

TEST(Placement, KeepsTheGroupsRelativePosesExactly) {
  const sim::TaskSpec spec = CoffeeWithRandomGroupPlacement();
  auto env = ToppledPodScene(5);
  const Pose X_MP_before = Compose(Inverse(env->ObjectPose_W("coffee_machine")), env->ObjectPose_W("coffee_pod"));
  auto asset = sim::ExtractFailureAsset(*env, "coffee_machine_lid", {"coffee_machine", "coffee_pod"});
  ASSERT_TRUE(asset.ok());
  std::mt19937_64 rng(42);
  auto layout = sim::SampleFailureLayout(spec, sim::BuildModel(spec).objects, *asset, rng);
  ASSERT_TRUE(layout.ok()) << layout.status();
  const Pose X_MP_after = Compose(Inverse(layout->X_WO.at("coffee_machine")), layout->X_WO.at("coffee_pod"));
  EXPECT_LT((X_MP_after.p - X_MP_before.p).norm(), 1e-9);
  EXPECT_LT(AngleBetween(X_MP_after.q, X_MP_before.q), 1e-9);
  // The group moved (a new place), and stays where put once the scene settles.
  EXPECT_GT((layout->X_WO.at("coffee_machine").p - env->ObjectPose_W("coffee_machine").p).norm(), 1e-3);
  ASSERT_TRUE(env->ResetToLayout(1, *layout).ok());
  const Pose X_MP_settled = Compose(Inverse(env->ObjectPose_W("coffee_machine")), env->ObjectPose_W("coffee_pod"));
  EXPECT_LT((X_MP_settled.p - X_MP_before.p).norm(), 0.003);
  EXPECT_LT(AngleBetween(X_MP_settled.q, X_MP_before.q), 0.05);
  EXPECT_NEAR(env->LidAngle_rad(), asset->joints_rad.at("coffee_lid_hinge"), 0.05);
}

TEST(Placement, IsValidForFiftySeeds) {
  const sim::TaskSpec spec = Task("coffee_d1");
  const auto objects = sim::BuildModel(spec).objects;
  auto pod = sim::ParseFailureAsset(kPodAsset, "pod");
  ASSERT_TRUE(pod.ok());
  pod->task_id = "coffee_d1";
  for (uint64_t seed = 0; seed < 50; ++seed) {
    std::mt19937_64 rng(seed);
    auto layout = sim::SampleFailureLayout(spec, objects, *pod, rng);
    ASSERT_TRUE(layout.ok()) << layout.status();
    EXPECT_TRUE(sim::GroupPlacementValid(objects, *pod, *layout)) << seed;
    const Eigen::Vector3d p = layout->X_WO.at("coffee_pod").p, m = layout->X_WO.at("coffee_machine").p;
    EXPECT_TRUE(sim::InReach_W(p)) << seed;
    EXPECT_GT(std::hypot(p.x() - m.x(), p.y() - m.y()), sim::kCoffeePodRadius_m + 0.13) << seed;
    // The rest of the scene follows the task's own ranges.
    EXPECT_GE(m.x(), 0.05 - 1e-9);
    EXPECT_LE(m.x(), 0.15 + 1e-9);
    EXPECT_NEAR(p.z(), sim::kTableTop_m + 0.0243, 1e-9);  // the member keeps its height above the table
  }
}

TEST(Placement, ATaskRangeSkillKeepsItsAnchorWhereTheTaskPutsIt) {
  const sim::TaskSpec spec = Task("coffee_d0");  // the machine: x 0, y -0.1, yaw -30 degrees
  ASSERT_EQ(sim::FindResetSkill(spec, "coffee_machine_lid")->group_placement, "task_range");
  const auto objects = sim::BuildModel(spec).objects;
  const sim::FailureAsset asset = MachineAndPodAsset();
  for (uint64_t seed = 0; seed < 10; ++seed) {
    std::mt19937_64 rng(seed);
    auto layout = sim::SampleFailureLayout(spec, objects, asset, rng);
    ASSERT_TRUE(layout.ok()) << layout.status();
    const Pose& X_WM = layout->X_WO.at("coffee_machine");
    EXPECT_NEAR(X_WM.p.x(), 0.0, 1e-6) << seed;
    EXPECT_NEAR(X_WM.p.y(), -0.1, 1e-6) << seed;
    const Eigen::Vector3d x_W = X_WM.q * Eigen::Vector3d::UnitX();
    EXPECT_NEAR(std::atan2(x_W.y(), x_W.x()), -M_PI / 6, 1e-3) << seed;
  }
}

// A pod asset standing upright (a pod dropped mid-carry), of coffee_d0's "task_range" pod skill.
constexpr char kStandingPodAsset[] = R"({"flare_failure_asset": 1, "task_id": "coffee_d0", "skill": "coffee_pod",
  "anchor": "coffee_pod",
  "objects": [{"name": "coffee_pod", "p_GO_m": [0, 0, 0.0231], "q_GO_wxyz": [1, 0, 0, 0]}]})";

// coffee_d0's pod skill environment with the one standing-pod asset above.
absl::StatusOr<sim::TaskSpec> StandingPodResetSpec() {
  auto standing = sim::ParseFailureAsset(kStandingPodAsset, "standing");
  if (!standing.ok()) return standing.status();
  return sim::MakeResetTaskSpec(Task("coffee_d0"), "coffee_pod", {*standing});
}

TEST(Placement, AStandingPodIsPlacedOutsideTheTasksRangeNearIt) {
  const sim::TaskSpec spec = Task("coffee_d0");
  const auto objects = sim::BuildModel(spec).objects;
  auto standing = sim::ParseFailureAsset(kStandingPodAsset, "standing");
  ASSERT_TRUE(standing.ok()) << standing.status();
  const sim::PlacementRange& range = spec.placement[1];
  ASSERT_EQ(range.object, "coffee_pod");
  for (uint64_t seed = 0; seed < 30; ++seed) {
    std::mt19937_64 rng(seed);
    auto layout = sim::SampleFailureLayout(spec, objects, *standing, rng);
    ASSERT_TRUE(layout.ok()) << layout.status();
    const Eigen::Vector3d p = layout->X_WO.at("coffee_pod").p;
    EXPECT_FALSE(sim::InTaskRange(range, p)) << seed;
    EXPECT_TRUE(sim::InTaskRange(range, p, sim::kMisplacedReach_m)) << seed;
    EXPECT_TRUE(sim::GroupPlacementValid(objects, *standing, *layout)) << seed;
  }
  // A lying pod of the same skill stays inside the range, as before.
  auto lying = sim::ParseFailureAsset(kPodAsset, "pod");
  ASSERT_TRUE(lying.ok());
  std::mt19937_64 rng(3);
  auto layout = sim::SampleFailureLayout(spec, objects, *lying, rng);
  ASSERT_TRUE(layout.ok()) << layout.status();
  EXPECT_TRUE(sim::InTaskRange(range, layout->X_WO.at("coffee_pod").p, 0.0));
}

TEST(Placement, IsDeterministicPerSeed) {
  const sim::TaskSpec spec = CoffeeWithRandomGroupPlacement();
  const auto objects = sim::BuildModel(spec).objects;
  const sim::FailureAsset asset = MachineAndPodAsset();
  auto draw = [&](uint64_t seed) {
    std::mt19937_64 rng(seed);
    auto l = sim::SampleFailureLayout(spec, objects, asset, rng);
    EXPECT_TRUE(l.ok()) << l.status();
    return l->X_WO.at("coffee_pod").p;
  };
  EXPECT_EQ(draw(7), draw(7));
  EXPECT_NE(draw(7), draw(8));
}

TEST(Placement, ImpossibleGroupIsAFailedPrecondition) {
  const sim::TaskSpec spec = Task("coffee_d0");
  auto pod = sim::ParseFailureAsset(kPodAsset, "pod");
  ASSERT_TRUE(pod.ok());
  // A second member 0.9 m away can never lie on the table with the first.
  pod->objects.push_back({"coffee_machine", Pose{}});
  pod->objects.back().X_GO.p = Eigen::Vector3d(0.9, 0, 0);
  std::mt19937_64 rng(1);
  auto l = sim::SampleFailureLayout(spec, sim::BuildModel(spec).objects, *pod, rng);
  EXPECT_EQ(l.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(l.status().message(), HasSubstr("no valid placement of the coffee_pod failure asset"));
}

// ---- stage 4: where the hand starts --------------------------------------------------------------

// The toppled-pod asset with a hand 15 cm above the pod, pointing down, fingers closed.
sim::FailureAsset PodAssetWithHand() {
  auto pod = sim::ParseFailureAsset(kPodAsset, "pod");
  EXPECT_TRUE(pod.ok());
  sim::FailureAssetHand hand;
  hand.X_GE.p = Eigen::Vector3d(0.0, 0.0, 0.15);
  hand.X_GE.q = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  hand.gripper_closed = true;
  pod->hand = hand;
  return *pod;
}

// The grip site in the frame of the pod's group, after Reset(seed) of the pod skill's environment
// with the given share of hand starts.
Pose HandInGroupAfterReset(double hand_start_prob, uint64_t seed, double* opening_m) {
  auto spec = sim::MakeResetTaskSpec(Task("coffee_d0"), "coffee_pod", {PodAssetWithHand()});
  EXPECT_TRUE(spec.ok()) << spec.status();
  for (auto& skill : spec->reset_skills) skill.hand_start_prob = hand_start_prob;
  auto env = sim::Env::Create(*spec);
  EXPECT_TRUE(env.ok()) << env.status();
  EXPECT_TRUE((*env)->Reset(seed).ok());
  *opening_m = (*env)->GripperOpening_m();
  return Compose(Inverse(sim::GroupFrame_W((*env)->ObjectPose_W("coffee_pod"))), (*env)->EefPose_W());
}

TEST(ResetScene, StartsWithTheHandWhereTheFailureLeftIt) {
  double opening_m = 0;
  const Pose X_GE = HandInGroupAfterReset(1.0, 3, &opening_m);
  EXPECT_LT((X_GE.p - PodAssetWithHand().hand->X_GE.p).norm(), 0.02) << X_GE.p.transpose();
  EXPECT_LT(AngleBetween(X_GE.q, PodAssetWithHand().hand->X_GE.q), 0.1);
  EXPECT_LT(opening_m, 0.01);  // closed, as recorded
}

TEST(ResetScene, StartsFromHomeWhenTheShareIsZero) {
  double opening_m = 0;
  const Pose X_GE = HandInGroupAfterReset(0.0, 3, &opening_m);
  EXPECT_GT((X_GE.p - PodAssetWithHand().hand->X_GE.p).norm(), 0.1) << X_GE.p.transpose();
  EXPECT_GT(opening_m, 0.07);  // open, as at home
}

TEST(HomeArm, MovesOnlyTheArm) {
  auto env = ToppledPodScene(4);
  ASSERT_TRUE(env->Step({0.5, 0.3, -0.5, 0, 0, 0, 1}).ok());
  for (int t = 0; t < 20; ++t) ASSERT_TRUE(env->Step({0.5, 0.3, -0.5, 0, 0, 0, 1}).ok());
  const Pose X_WP = env->ObjectPose_W("coffee_pod");
  auto home = sim::Env::Create(Task("coffee_d0"));
  ASSERT_TRUE(home.ok());
  ASSERT_TRUE((*home)->Reset(9).ok());
  ASSERT_GT((env->EefPose_W().p - (*home)->EefPose_W().p).norm(), 0.05);
  ASSERT_TRUE(env->HomeArm(9).ok());
  EXPECT_LT((env->EefPose_W().p - (*home)->EefPose_W().p).norm(), 0.01);
  EXPECT_GT(env->GripperOpening_m(), 0.07);
  EXPECT_LT((env->ObjectPose_W("coffee_pod").p - X_WP.p).norm(), 0.005);
}

// ---- stage 3 from files, stage 5 ------------------------------------------------------------------

// Synthetic failures -> assets for one skill, in this test's directory.
std::vector<sim::FailureAsset> SyntheticAssets(const sim::TaskSpec& spec, const std::string& skill, int episodes,
                                               const std::string& dir) {
  reset::SyntheticOptions o;
  o.episodes_per_skill = episodes;
  o.skill_filter = skill;
  auto failures = reset::MakeSyntheticFailures(spec, o, dir + "/mined");
  EXPECT_TRUE(failures.ok()) << failures.status();
  auto read = reset::ReadMinedFailures(dir + "/mined/failures.jsonl", spec);
  EXPECT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->size(), failures->size());
  auto sum = reset::ExtractAssets(spec, *read, dir + "/assets", skill);
  EXPECT_TRUE(sum.ok()) << sum.status();
  auto assets = sim::ReadFailureAssetDir(dir + "/assets", spec.id, skill);
  EXPECT_TRUE(assets.ok()) << assets.status();
  return *assets;
}

TEST(Extraction, FromFilesRecordsTheHandOfEveryFailure) {
  const std::string dir = TestDir();
  auto assets = SyntheticAssets(Task("stack_three_d0"), "cubeC", 2, dir);
  ASSERT_FALSE(assets.empty());
  auto read = reset::ReadMinedFailures(dir + "/mined/failures.jsonl", Task("stack_three_d0"));
  ASSERT_TRUE(read.ok());
  auto states = reset::FailureStates(*read, "cubeC");
  ASSERT_TRUE(states.ok()) << states.status();
  ASSERT_EQ(states->size(), read->size());
  for (const auto& a : assets) {
    ASSERT_TRUE(a.hand.has_value()) << a.source_json;
    // The hand lies within the arm's workspace around the group, not at G's origin.
    EXPECT_GT(a.hand->X_GE.p.z(), 0.0);
    EXPECT_LT(a.hand->X_GE.p.norm(), 1.0);
  }
}

// The skill's condition is false on the failure scene and true after its expert, on a fixed seed,
// the hand starting at home (hand_start_prob 0) or where the failure left it (1).
void ExpectExpertResets(const std::string& task, const std::string& skill, uint64_t seed,
                        double hand_start_prob = 0.0) {
  const sim::TaskSpec spec = Task(task);
  auto assets = SyntheticAssets(spec, skill, 4, TestDir());
  ASSERT_FALSE(assets.empty());
  auto reset_spec = sim::MakeResetTaskSpec(spec, skill, assets);
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  for (auto& s : reset_spec->reset_skills) s.hand_start_prob = hand_start_prob;
  auto env = sim::Env::Create(*reset_spec);
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(seed).ok());
  EXPECT_FALSE((*env)->ResetSkillSuccess());
  EXPECT_FALSE((*env)->Success());
  auto expert = sim::ScriptedExpert::Create(*reset_spec, seed);
  ASSERT_TRUE(expert.ok()) << expert.status();
  auto ep = sim::RunExpertEpisode(**env, **expert);
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_TRUE(ep->success) << skill << " seed " << seed << " after " << ep->steps << " steps";
  EXPECT_TRUE((*env)->ResetSkillSuccess());
}

TEST(ResetExpert, CoffeePodStandsThePodUp) { ExpectExpertResets("coffee_d0", "coffee_pod", 0); }
TEST(ResetExpert, CubeCIsSetFlat) { ExpectExpertResets("stack_three_d0", "cubeC", 0); }
TEST(ResetExpert, CoffeeLidIsOpened) { ExpectExpertResets("coffee_d0", "coffee_machine_lid", 0); }
TEST(ResetExpert, TripodIsStoodUp) { ExpectExpertResets("threading_d0", "tripod", 0); }
TEST(ResetExpert, CoffeeLidIsOpenedFromTheFailuresHand) { ExpectExpertResets("coffee_d0", "coffee_machine_lid", 0, 1.0); }

// A lying pod is turned short of upright and lowered; the lowering ends the moment its lower edge
// touches the table (pressing it on toward the target twisted it past its tipping angle).
TEST(ResetExpert, CoffeePodIsLetGoAsItTouchesTheTable) {
  const sim::TaskSpec spec = Task("coffee_d0");
  auto assets = SyntheticAssets(spec, "coffee_pod", 4, TestDir());
  ASSERT_FALSE(assets.empty());
  auto reset_spec = sim::MakeResetTaskSpec(spec, "coffee_pod", assets);
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  auto env = sim::Env::Create(*reset_spec);
  ASSERT_TRUE(env.ok()) << env.status();
  auto clearance_m = [&] {
    const Pose X = (*env)->ObjectPose_W("coffee_pod");
    const double a = sim::AxisTiltFromVertical_rad(X);
    return X.p.z() - sim::kTableTop_m - sim::kCoffeePodRadius_m * std::sin(a) - sim::kCoffeePodHalfHeight_m * std::cos(a);
  };
  int touched_lowerings = 0;
  for (uint64_t seed = 0; seed < 10; ++seed) {
    SCOPED_TRACE(seed);
    ASSERT_TRUE((*env)->Reset(seed).ok());
    auto expert = sim::ScriptedExpert::Create(*reset_spec, seed);
    ASSERT_TRUE(expert.ok()) << expert.status();
    int touching_steps = 0;  // control steps of the lowering with the pod's edge on the table
    for (int t = 0; t < reset_spec->horizon_steps; ++t) {
      auto r = (*env)->Step((*expert)->Act(**env));
      ASSERT_TRUE(r.ok()) << r.status();
      if ((*expert)->PhaseName() == "lower_coffee_pod" && clearance_m() < 0.003) ++touching_steps;
    }
    EXPECT_LE(touching_steps, 3);
    touched_lowerings += touching_steps > 0;
  }
  EXPECT_GE(touched_lowerings, 3);
}

// The pod skill (hand_home_tol_m 0.03) is done only once the hand is back home: the same episode
// without that rule ends earlier, with the hand still out at the pod.
TEST(ResetSkillSuccess, ThePodSkillEndsWithTheHandHome) {
  const sim::TaskSpec spec = Task("coffee_d0");
  auto assets = SyntheticAssets(spec, "coffee_pod", 4, TestDir());
  ASSERT_FALSE(assets.empty());
  auto first_success = [&](double hand_home_tol_m, double* from_home_m) {
    auto reset_spec = sim::MakeResetTaskSpec(spec, "coffee_pod", assets);
    EXPECT_TRUE(reset_spec.ok()) << reset_spec.status();
    for (auto& s : reset_spec->reset_skills) s.hand_home_tol_m = hand_home_tol_m;
    auto env = sim::Env::Create(*reset_spec);
    EXPECT_TRUE(env.ok()) << env.status();
    EXPECT_TRUE((*env)->Reset(0).ok());
    auto expert = sim::ScriptedExpert::Create(*reset_spec, 0);
    EXPECT_TRUE(expert.ok()) << expert.status();
    for (int t = 0; t < reset_spec->horizon_steps; ++t) {
      EXPECT_TRUE((*env)->Step((*expert)->Act(**env)).ok());
      if ((*env)->Success()) {
        *from_home_m = ((*env)->EefPose_W().p - (*env)->HomeEefPose_W().p).norm();
        return t;
      }
    }
    return -1;
  };
  double home_m = 1, scene_only_m = 0;
  const int home = first_success(0.03, &home_m), scene_only = first_success(0.0, &scene_only_m);
  ASSERT_GT(scene_only, 0);
  ASSERT_GT(home, scene_only);
  EXPECT_LE(home_m, 0.03);
  EXPECT_GT(scene_only_m, 0.1);
}

// The pod skill keeps its scenes in the task's range ("task_range"), and its expert sets the pod
// back inside that range (a second pick from the top once it stands), where the task's policy
// learned to pick it; it used to land wherever was free nearest, up to 14 cm out.
TEST(ResetExpert, ATaskRangePodIsSetDownInTheTasksRange) {
  const sim::TaskSpec spec = Task("coffee_d0");
  auto assets = SyntheticAssets(spec, "coffee_pod", 4, TestDir());
  ASSERT_FALSE(assets.empty());
  auto reset_spec = sim::MakeResetTaskSpec(spec, "coffee_pod", assets);
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  const sim::PlacementRange& range = spec.placement[1];
  ASSERT_EQ(range.object, "coffee_pod");
  auto env = sim::Env::Create(*reset_spec);
  ASSERT_TRUE(env.ok()) << env.status();
  int successes = 0;
  for (uint64_t seed = 0; seed < 16 && successes < 3; ++seed) {
    ASSERT_TRUE((*env)->Reset(seed).ok());
    auto expert = sim::ScriptedExpert::Create(*reset_spec, seed);
    ASSERT_TRUE(expert.ok()) << expert.status();
    auto ep = sim::RunExpertEpisode(**env, **expert);
    ASSERT_TRUE(ep.ok()) << ep.status();
    if (!ep->success) continue;
    ++successes;
    const Eigen::Vector3d p = (*env)->ObjectPose_W("coffee_pod").p;
    EXPECT_GT(p.x(), range.x_min_m - 0.03) << "seed " << seed;
    EXPECT_LT(p.x(), range.x_max_m + 0.03) << "seed " << seed;
    EXPECT_GT(p.y(), range.y_min_m - 0.03) << "seed " << seed;
    EXPECT_LT(p.y(), range.y_max_m + 0.03) << "seed " << seed;
  }
  EXPECT_GE(successes, 2);
}

// A pod standing out of the task's range skips the stand-up stage: picked from the top, set down
// in the range, the hand home; the skill's success needs the range (Env::ResetSkillSuccess).
TEST(ResetExpert, APodStandingOutOfRangeIsCarriedBackWithoutStandingItUp) {
  auto reset_spec = StandingPodResetSpec();
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  auto env = sim::Env::Create(*reset_spec);
  ASSERT_TRUE(env.ok()) << env.status();
  int successes = 0;
  for (uint64_t seed = 0; seed < 4; ++seed) {
    ASSERT_TRUE((*env)->Reset(seed).ok());
    EXPECT_TRUE((*env)->OodPredicates().at("pod_out_of_range")) << "seed " << seed;
    EXPECT_FALSE((*env)->Success()) << "seed " << seed;
    auto expert = sim::ScriptedExpert::Create(*reset_spec, seed);
    ASSERT_TRUE(expert.ok()) << expert.status();
    bool turned = false;
    int steps = 0;
    while (!(*expert)->Finished() && !(*env)->Success() && steps < reset_spec->horizon_steps) {
      turned = turned || (*expert)->PhaseName() == "turn_coffee_pod";
      ASSERT_TRUE((*env)->Step((*expert)->Act(**env)).ok());
      ++steps;
    }
    EXPECT_FALSE(turned) << "seed " << seed;
    if ((*env)->Success()) {
      ++successes;
      EXPECT_FALSE((*env)->OodPredicates().at("pod_out_of_range")) << "seed " << seed;
    }
  }
  EXPECT_GE(successes, 3);
}

// The exact state of `reset_spec`'s scene for `seed`, and where its pod stands.
std::vector<double> StandingPodSceneState(const sim::TaskSpec& reset_spec, uint64_t seed, Eigen::Vector3d* p_W_pod) {
  auto env = sim::Env::Create(reset_spec);
  EXPECT_TRUE(env.ok()) << env.status();
  EXPECT_TRUE((*env)->Reset(seed).ok());
  *p_W_pod = (*env)->ObjectPose_W("coffee_pod").p;
  return (*env)->GetFlatState();
}

TEST(ResetDemos, StartFromTheGivenStatesNotNewScenes) {
  auto reset_spec = StandingPodResetSpec();
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  Eigen::Vector3d p_W_start, p_W_seed0;
  const std::vector<double> start = StandingPodSceneState(*reset_spec, 41, &p_W_start);
  StandingPodSceneState(*reset_spec, 0, &p_W_seed0);
  ASSERT_GT((p_W_start - p_W_seed0).norm(), 0.01);  // the attempt's own scene would be elsewhere
  const std::string dir = TestDir();
  reset::DemoOptions o;
  o.num_demos = 1;
  o.max_attempts = 4;
  o.seed = 0;
  o.out_path = dir + "/from_state.hdf5";
  o.start_states = {start};
  auto stats = reset::RecordResetDemos(*reset_spec, o);
  ASSERT_TRUE(stats.ok()) << stats.status();
  auto reader = data::DatasetReader::Open(o.out_path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  auto rec = (*reader)->ReadDemo("demo_0");
  ASSERT_TRUE(rec.ok()) << rec.status();
  auto env = sim::Env::Create(*reset_spec);
  ASSERT_TRUE(env.ok());
  ASSERT_TRUE((*env)->Reset(0).ok());
  ASSERT_TRUE((*env)->SetFlatState(rec->states.at(0)).ok());
  EXPECT_LT(((*env)->ObjectPose_W("coffee_pod").p - p_W_start).norm(), 0.005);  // settled where it stood
}

TEST(ResetDemos, AStartStateOfTheWrongSizeIsInvalid) {
  auto reset_spec = StandingPodResetSpec();
  ASSERT_TRUE(reset_spec.ok()) << reset_spec.status();
  reset::DemoOptions o;
  o.num_demos = 0;
  o.max_attempts = 1;
  o.start_states = {{0.0, 1.0, 2.0}};
  auto stats = reset::RecordResetDemos(*reset_spec, o);
  EXPECT_EQ(stats.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(stats.status().message(), HasSubstr("start state 0"));
}

TEST(MinedFailures, MalformedLineNamesLineAndField) {
  const std::string dir = TestDir();
  std::ofstream(dir + "/failures.jsonl") << R"({"episode_id": "e", "task_id": "coffee_d0", "dataset": "r.hdf5", "demo": "demo_0"})"
                                         << "\n";
  auto f = reset::ReadMinedFailures(dir + "/failures.jsonl", Task("coffee_d0"));
  EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(f.status().message(), HasSubstr("failures.jsonl:1: field 'analysis' must be an object"));
}

TEST(MinedFailures, UnknownResetObjectIsRejectedByTheArbitersRules) {
  const std::string dir = TestDir();
  std::ofstream(dir + "/failures.jsonl")
      << R"({"episode_id": "e", "task_id": "coffee_d0", "dataset": "r.hdf5", "demo": "demo_0", "analysis": )"
      << R"({"failure_reason": "x", "recovery_strategy": "reset", "reset_object": "needle", "error_group": ["needle"],)"
      << R"( "failure_timestep": 3, "failure_description": "", "confidence": 0.5}})" << "\n";
  auto f = reset::ReadMinedFailures(dir + "/failures.jsonl", Task("coffee_d0"));
  EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(f.status().message(), HasSubstr("failures.jsonl:1: field 'analysis'"));
}

TEST(ResetDemos, WritesASourceThatNamesItsSkill) {
  const sim::TaskSpec spec = Task("coffee_d0");
  const std::string dir = TestDir();
  auto assets = SyntheticAssets(spec, "coffee_pod", 2, dir);
  ASSERT_FALSE(assets.empty());
  auto reset_spec = sim::MakeResetTaskSpec(spec, "coffee_pod", assets);
  ASSERT_TRUE(reset_spec.ok());
  reset::DemoOptions o;
  o.num_demos = 1;
  o.max_attempts = 10;
  o.out_path = dir + "/src.hdf5";
  auto stats = reset::RecordResetDemos(*reset_spec, o);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->successes, 1);
  EXPECT_TRUE(fs::exists(o.out_path));
}

}  // namespace
}  // namespace flare
