// Scripted expert plan for ThreePieceAssembly.
#include <algorithm>
#include <cmath>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {

std::vector<Phase> ThreePiecePlan(const Style& st) {
  std::vector<Phase> plan;
  // Piece 1: grasp the ridge's top cube with the fingers across the ridge.
  AddPick(plan, "piece_1", 0.068, kTableTop_m + 0.25, st, [](const Env& env) {
    const Pose X = env.ObjectPose_W("piece_1");
    return TopDownGrasp(X.q * Eigen::Vector3d::UnitX(), env.EefPose_W().q);
  });
  AddPlace(plan, "piece_1",
           [](const Env& env) {
             const Pose base = env.ObjectPose_W("base"), p1 = env.ObjectPose_W("piece_1");
             const double yaw = NearestSymmetricYaw(YawOf(base.q), 0.0, M_PI / 2, YawOf(p1.q));
             return PlaceGoal{Eigen::Vector3d(base.p.x(), base.p.y(), kTableTop_m + 0.0175), yaw - YawOf(p1.q)};
           },
           0.08, st, 0.003);
  // Piece 2: grasp the top cube; its slot (local x) goes along piece 1's ridge (local y).
  AddPick(plan, "piece_2", 0.086, kTableTop_m + 0.33, st, [](const Env& env) { return GraspAboutBoxAxes(env, "piece_2"); });
  AddPlace(plan, "piece_2",
           [](const Env& env) {
             const Pose base = env.ObjectPose_W("base"), p1 = env.ObjectPose_W("piece_1"), p2 = env.ObjectPose_W("piece_2");
             const double yaw = NearestSymmetricYaw(YawOf(p1.q), M_PI / 2, M_PI, YawOf(p2.q));
             return PlaceGoal{Eigen::Vector3d(p1.p.x(), p1.p.y(), base.p.z() + 0.079), yaw - YawOf(p2.q)};
           },
           0.08, st, 0.003);
  return plan;
}

}  // namespace flare::sim
