// Scripted expert plan for Threading: pick the needle by its handle, turn the shaft toward the
// tripod's ring, line it up in front of the hole and push it through.
#include <algorithm>
#include <cmath>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

// Grip-site target that puts the shaft's tip `standoff_m - half length` in front of the ring
// along the hole's axis with the shaft level and pointing into the hole. The tripod's hole runs
// along its local x; the needle comes from the +x side, so its shaft (local +y) points along -x.
// The full needle orientation is controlled: a needle pitched in the grasp is levelled by tilting
// the hand about the finger axis, measured afresh every step.
Pose ThreadTarget(const Env& env, double standoff_m) {
  const Pose X_WT = env.ObjectPose_W("tripod");
  const Pose X_WN = env.ObjectPose_W("needle");
  const Eigen::Vector3d hole_axis_W = Horizontal(X_WT.q * Eigen::Vector3d::UnitX());
  const double yaw_target = std::atan2(-hole_axis_W.y(), -hole_axis_W.x()) - M_PI / 2;  // needle +y along -axis
  Pose X_WN_target;
  X_WN_target.q = QuatFromYaw(yaw_target);
  const Eigen::Vector3d tip_target_W =
      TripodRingCenter_W(X_WT) + (standoff_m - kNeedleShaftHalfLength_m) * hole_axis_W;
  const Eigen::Vector3d p_NT_N(kNeedleShaftCenter_m[0], kNeedleShaftCenter_m[1] + kNeedleShaftHalfLength_m,
                               kNeedleShaftCenter_m[2]);
  X_WN_target.p = tip_target_W - X_WN_target.q * p_NT_N;
  // Keep the grasp as it is now: the hand goes where the measured hand-needle offset puts it.
  const Pose X_NE = Compose(Inverse(X_WN), env.EefPose_W());
  return Compose(X_WN_target, X_NE);
}

}  // namespace

std::vector<Phase> ThreadingPlan(const Style& st) {
  std::vector<Phase> plan;
  // Fingers across the handle, perpendicular to the shaft.
  AddPick(plan, "needle", 0.0, kTableTop_m + 0.22, st, [](const Env& env) {
    return TopDownGrasp(env.ObjectPose_W("needle").q * Eigen::Vector3d::UnitX(), env.EefPose_W().q);
  });
  auto travel_z = std::make_shared<double>(0.0);
  plan.push_back({"turn_needle",
                  [=](const Env& env) {
                    Pose X = ThreadTarget(env, 0.16);
                    X.p.z() = std::max(X.p.z(), *travel_z);
                    return X;
                  },
                  kClose, 0.01, 0.05, 0, 80, 1.0, [=](const Env& env) { *travel_z = env.EefPose_W().p.z(); }});
  plan.push_back({"line_up", [](const Env& env) { return ThreadTarget(env, 0.075); }, kClose, 0.001, 0.02, 5, 60, 0.6});
  plan.push_back({"insert", [](const Env& env) { return ThreadTarget(env, 0.0); }, kClose, 0.003, 0.03, 0, 80, 0.4});
  plan.push_back({"hold", [](const Env& env) { return ThreadTarget(env, 0.0); }, kClose, 0.002, 0.03, 10, 20, 0.4});
  // Carrying phases need the needle in the hand; a lost needle is picked up again.
  for (size_t i = plan.size() - 4; i < plan.size(); ++i) {
    plan[i].hold_object = "needle";
    plan[i].retry_from = 0;
  }
  return plan;
}

}  // namespace flare::sim
