// Scripted expert plans for Stack and StackThree.
#include <algorithm>
#include <cmath>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {

// Place goals sit 4 mm above the rest height: press 12 mm below the goal and let go once the cube is
// within 2 mm of resting on the one below.
constexpr LowerStyle kStackLower{0.012, 0.002, true};

std::vector<Phase> StackPlan(const TaskSpec& spec, const Style& style) {
  Style st = style;
  st.travel_high = true;  // a cube just stacked stands next to the next one to pick
  // Fully open (80 mm) over 40-50 mm cubes with no neighbour close by: a policy that arrives 15 mm
  // off centre still straddles the cube. The default partial opening (56 mm) left about 3 mm, and
  // cloned policies stalled with a finger on the cube's top (docs/policy.md).
  st.open = kOpen;
  std::vector<Phase> plan;
  auto box_grasp = [](const std::string& obj) {
    return [obj](const Env& env) { return GraspAboutBoxAxes(env, obj); };
  };
  const double top = kTableTop_m;
  // Cube A is lowered by kStackLower, cube C by the default; both settle first when the task asks.
  LowerStyle lower_a = kStackLower, lower_c;
  lower_a.settle_before_release = lower_c.settle_before_release = spec.expert_settle_before_release;
  AddPick(plan, "cubeA", 0.0, top + 0.16, st, box_grasp("cubeA"));
  AddPlace(plan, "cubeA",
           [](const Env& env) {
             return PlaceGoal{env.ObjectPose_W("cubeB").p + Eigen::Vector3d(0, 0, 0.025 + 0.02 + 0.004), 0.0};
           },
           0.04, st, 0.003, lower_a);
  // Cube A must rest on B before the next step; otherwise pick it again.
  AddVerify(plan, "approach_cubeA", [](const Env& env) {
    const Pose A = env.ObjectPose_W("cubeA"), B = env.ObjectPose_W("cubeB");
    return A.p.z() > B.p.z() + 0.03 && std::hypot(A.p.x() - B.p.x(), A.p.y() - B.p.y()) < 0.02;
  });
  if (spec.kind == TaskKind::kStackThree) {
    AddPick(plan, "cubeC", 0.0, top + 0.2, st, box_grasp("cubeC"));
    AddPlace(plan, "cubeC",
             [](const Env& env) {
               return PlaceGoal{env.ObjectPose_W("cubeA").p + Eigen::Vector3d(0, 0, 0.02 + 0.02 + 0.004), 0.0};
             },
             0.04, st, 0.003, lower_c);
  }
  plan.push_back({"retreat_up", [](const Env& env) {
                    Pose X = env.EefPose_W();
                    X.p.z() = std::max(X.p.z(), kTableTop_m + 0.25);
                    return X;
                  },
                  kOpen, 0.01, 0.1, 0, 20});
  return plan;
}

}  // namespace flare::sim
