// Success checks and OOD predicates on constructed scenes (no physics): the oracle's ground truth.
#include "core/sim/task_logic.h"

#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <set>

#include "core/sim/model_builder.h"

namespace flare::sim {
namespace {

class FakeScene : public SceneQuery {
 public:
  std::map<std::string, Pose> poses, initial;
  std::set<std::string> grasped;
  std::set<std::pair<std::string, std::string>> contacts;
  double lid_rad = 0.0;
  std::set<std::string> moving;  // objects not at rest

  Pose ObjectPose_W(const std::string& o) const override { return poses.at(o); }
  Pose InitialObjectPose_W(const std::string& o) const override {
    return initial.count(o) ? initial.at(o) : poses.at(o);
  }
  bool IsGrasping(const std::string& o) const override { return grasped.count(o) > 0; }
  bool InContact(const std::string& a, const std::string& b) const override {
    return contacts.count({a, b}) || contacts.count({b, a});
  }
  double LidAngle_rad() const override { return lid_rad; }
  bool AtRest(const std::string& o) const override { return moving.count(o) == 0; }
  void Put(const std::string& o, double x, double y, double z, Eigen::Quaterniond q = Eigen::Quaterniond::Identity()) {
    poses[o] = Pose{Eigen::Vector3d(x, y, z), q};
  }
};

Eigen::Quaterniond Tilt(double rad) { return Eigen::Quaterniond(Eigen::AngleAxisd(rad, Eigen::Vector3d::UnitX())); }

TEST(TaskLogicTest, StackSucceedsOnlyWhenReleasedOnTop) {
  FakeScene s;
  s.Put("cubeB", 0, 0, 0.825);
  s.Put("cubeA", 0, 0, 0.87);
  s.contacts.insert({"cubeA", "cubeB"});
  EXPECT_TRUE(TaskSuccess(TaskKind::kStack, s));
  s.grasped.insert("cubeA");
  EXPECT_FALSE(TaskSuccess(TaskKind::kStack, s)) << "still held";
  s.grasped.clear();
  s.Put("cubeA", 0, 0, 0.82);
  EXPECT_FALSE(TaskSuccess(TaskKind::kStack, s)) << "beside B, not on it";
}

TEST(TaskLogicTest, StackThreeNeedsCOnA) {
  FakeScene s;
  s.Put("cubeB", 0, 0, 0.825);
  s.Put("cubeA", 0, 0, 0.87);
  s.Put("cubeC", 0, 0, 0.91);
  s.contacts = {{"cubeA", "cubeB"}, {"cubeC", "cubeA"}};
  EXPECT_TRUE(TaskSuccess(TaskKind::kStackThree, s));
  s.contacts.erase({"cubeC", "cubeA"});
  EXPECT_FALSE(TaskSuccess(TaskKind::kStackThree, s));
  EXPECT_EQ(TaskSubtaskSignals(TaskKind::kStackThree, s).at("stack_1"), 1);
}

TEST(TaskLogicTest, StackThreeTiltedCubeIsOod) {
  FakeScene s;
  s.Put("cubeA", 0, 0, 0.82);
  s.Put("cubeB", 0.1, 0, 0.825);
  s.Put("cubeC", -0.1, 0, 0.83, Tilt(0.6));
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kStackThree, s).at("cubeC_tilted"));
  s.moving.insert("cubeC");  // still tumbling: not yet a failure
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kStackThree, s).at("cubeC_tilted"));
  s.moving.clear();
  s.Put("cubeC", -0.1, 0, 0.82, Tilt(M_PI / 2));  // on another face: flat again
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kStackThree, s).at("cubeC_tilted"));
  s.Put("cubeC", -0.1, 0, 0.3);
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kStackThree, s).at("cubeC_off_table"));
}

// A coffee scene with the machine at the origin, unrotated.
FakeScene CoffeeScene(double pod_dx_m, double pod_z_above_floor_m, double lid_rad, double pod_tilt_rad = 0) {
  FakeScene s;
  s.Put("coffee_machine", 0, 0, kTableTop_m);
  const double z = kTableTop_m + kCoffeeHolderFloorTop_m + kCoffeePodHalfHeight_m + pod_z_above_floor_m;
  s.Put("coffee_pod", kCoffeeHolderCenter_m[0] + pod_dx_m, kCoffeeHolderCenter_m[1], z, Tilt(pod_tilt_rad));
  s.lid_rad = lid_rad;
  return s;
}

TEST(TaskLogicTest, CoffeeSucceedsWithSeatedPodAndClosedLid) {
  EXPECT_TRUE(TaskSuccess(TaskKind::kCoffee, CoffeeScene(0.002, 0.0, 0.1)));
  EXPECT_FALSE(TaskSuccess(TaskKind::kCoffee, CoffeeScene(0.002, 0.0, 0.5))) << "lid open";
  EXPECT_FALSE(TaskSuccess(TaskKind::kCoffee, CoffeeScene(0.008, 0.0, 0.1))) << "pod off-centre";
  EXPECT_FALSE(TaskSuccess(TaskKind::kCoffee, CoffeeScene(0.0, 0.03, 0.1))) << "pod sitting on the rim";
}

TEST(TaskLogicTest, CoffeeOodPredicates) {
  FakeScene jammed = CoffeeScene(0.0, 0.03, 2.0, 0.4);
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kCoffee, jammed).at("pod_jammed"));
  jammed.moving.insert("coffee_pod");  // still sliding into the holder: not yet jammed
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, jammed).at("pod_jammed"));
  FakeScene lid = CoffeeScene(0.0, 0.03, 0.2);
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kCoffee, lid).at("lid_closed_on_unseated_pod"));
  lid.moving.insert("coffee_pod");  // the closing lid still pushing it: not yet a failure
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, lid).at("lid_closed_on_unseated_pod"));
  FakeScene toppled = CoffeeScene(0, 0, 2.0);
  toppled.Put("coffee_pod", -0.1, 0.2, kTableTop_m + 0.0243, Tilt(M_PI / 2));
  const auto p = TaskOodPredicates(TaskKind::kCoffee, toppled);
  EXPECT_TRUE(p.at("pod_toppled"));
  EXPECT_FALSE(p.at("pod_jammed"));
  toppled.moving.insert("coffee_pod");  // still rolling
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, toppled).at("pod_toppled"));
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, CoffeeScene(0.0, 0.0, 2.0)).at("pod_toppled"));
}

TEST(TaskLogicTest, APodLyingOffTheTableIsOffTheTableNotToppled) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -0.1, 0.6, 0.3, Tilt(M_PI / 2));  // on its side, beyond the table's edge
  const auto p = TaskOodPredicates(TaskKind::kCoffee, s);
  EXPECT_TRUE(p.at("pod_off_table"));
  EXPECT_FALSE(p.at("pod_toppled"));
}

// coffee_d0's range for the pod (configs/tasks/coffee_d0.json).
std::vector<PlacementRange> PodRange() {
  PlacementRange r;
  r.object = "coffee_pod";
  r.x_min_m = -0.13, r.x_max_m = -0.07, r.y_min_m = 0.17, r.y_max_m = 0.23;
  return {r};
}

TEST(TaskLogicTest, APodStandingAwayFromTheTasksRangeIsOutOfRange) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -0.03, 0.06, kTableTop_m + kCoffeePodHalfHeight_m);  // where a drop mid-carry leaves it
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range"));
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_toppled"));
  s.moving.insert("coffee_pod");  // still sliding after the drop
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range"));
}

TEST(TaskLogicTest, APodStandingWithinTheMarginOfTheRangeIsInRange) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -0.07 + kTaskRangeMargin_m - 0.002, 0.20, kTableTop_m + kCoffeePodHalfHeight_m);
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range"));
  s.Put("coffee_pod", -0.07 + kTaskRangeMargin_m + 0.002, 0.20, kTableTop_m + kCoffeePodHalfHeight_m);
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range"));
}

TEST(TaskLogicTest, APodHeldLyingOrOffTheTableTopIsNotOutOfRange) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -0.03, 0.06, kTableTop_m + kCoffeePodHalfHeight_m);
  s.grasped.insert("coffee_pod");
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range")) << "held";
  s.grasped.clear();
  s.Put("coffee_pod", -0.03, 0.06, kTableTop_m + 0.0243, Tilt(M_PI / 2));
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range")) << "lying: toppled";
  s.Put("coffee_pod", 0.05, -0.01, kTableTop_m + 0.175);  // standing on the machine's top
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kCoffee, s, PodRange()).at("pod_out_of_range")) << "not on the table top";
}

// A pod flung off the table came to rest at table height 13 m away in one re-made hand-labelled
// episode (coffee_d0 seed 300203, labelled unrecoverable): off the table it is out of scope, not
// the pod skill's.
TEST(TaskLogicTest, APodStandingAtTableHeightBeyondItsEdgeIsOffTheTableNotOutOfRange) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -4.0, -13.2, kTableTop_m + kCoffeePodHalfHeight_m);
  const auto p = TaskOodPredicates(TaskKind::kCoffee, s, PodRange());
  EXPECT_FALSE(p.at("pod_out_of_range"));
  EXPECT_TRUE(p.at("pod_off_table"));
}

TEST(TaskLogicTest, WithoutTheTasksPlacementThereIsNoOutOfRangePredicate) {
  FakeScene s = CoffeeScene(0, 0, 2.0);
  s.Put("coffee_pod", -0.03, 0.06, kTableTop_m + kCoffeePodHalfHeight_m);
  EXPECT_EQ(TaskOodPredicates(TaskKind::kCoffee, s).count("pod_out_of_range"), 0u);
}

TEST(TaskLogicTest, ThreadingSuccessAndTripodPredicates) {
  FakeScene s;
  s.Put("tripod", 0, -0.15, kTableTop_m, QuatFromYaw(M_PI / 2));
  s.initial["tripod"] = s.poses["tripod"];
  const Eigen::Vector3d ring = TripodRingCenter_W(s.poses["tripod"]);
  // Needle yaw pi: its shaft (local +y) points along world -y, shaft centre 0.08 m from the handle.
  s.Put("needle", ring.x(), ring.y() + 0.08, ring.z(), QuatFromYaw(M_PI));
  EXPECT_TRUE(TaskSuccess(TaskKind::kThreading, s));
  s.Put("needle", ring.x(), ring.y() + 0.10, ring.z(), QuatFromYaw(M_PI));
  EXPECT_FALSE(TaskSuccess(TaskKind::kThreading, s));
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kThreading, s).at("tripod_knocked_over"));
  s.Put("tripod", 0.05, -0.15, kTableTop_m + 0.03, Tilt(1.2));
  const auto p = TaskOodPredicates(TaskKind::kThreading, s);
  EXPECT_TRUE(p.at("tripod_knocked_over"));
  EXPECT_TRUE(p.at("tripod_moved"));
  s.moving.insert("tripod");  // still rocking: not yet knocked over, but moved
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kThreading, s).at("tripod_knocked_over"));
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kThreading, s).at("tripod_moved"));
}

TEST(TaskLogicTest, ThreePieceAssemblySuccessAndPredicates) {
  FakeScene s;
  s.Put("base", 0, 0, kTableTop_m + 0.019);
  s.Put("piece_1", 0.005, 0, kTableTop_m + 0.017);
  s.Put("piece_2", 0.005, 0.004, kTableTop_m + 0.019 + 0.078);
  EXPECT_TRUE(TaskSuccess(TaskKind::kThreePieceAssembly, s));
  EXPECT_EQ(TaskSubtaskSignals(TaskKind::kThreePieceAssembly, s).at("insert_1"), 1);
  s.grasped.insert("piece_2");
  EXPECT_FALSE(TaskSuccess(TaskKind::kThreePieceAssembly, s));
  s.grasped.clear();
  s.Put("piece_1", 0.04, 0, kTableTop_m + 0.035, Tilt(0.4));
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kThreePieceAssembly, s).at("t_block_tilted"));
  s.moving.insert("piece_1");  // still wobbling: not yet tilted
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kThreePieceAssembly, s).at("t_block_tilted"));
  s.moving.clear();
  s.Put("piece_1", 0.0, 0, kTableTop_m + 0.017);
  s.Put("piece_2", 0.05, 0.0, kTableTop_m + 0.11);  // resting off-centre on the assembly
  EXPECT_TRUE(TaskOodPredicates(TaskKind::kThreePieceAssembly, s).at("u_block_misplaced"));
  s.moving.insert("piece_2");  // still sliding on the assembly
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kThreePieceAssembly, s).at("u_block_misplaced"));
  s.moving.clear();
  s.Put("piece_2", 0.2, 0.2, kTableTop_m + 0.06);  // upright on the table: its starting state
  EXPECT_FALSE(TaskOodPredicates(TaskKind::kThreePieceAssembly, s).at("u_block_misplaced"));
}

}  // namespace
}  // namespace flare::sim
