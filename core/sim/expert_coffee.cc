// Scripted expert plan for Coffee: pick the pod, drop it into the holder, push the lid shut.
#include <algorithm>
#include <cmath>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

// A grip-site target given in the coffee machine's frame, pointing down with the fingers along
// the machine's x axis (across its front).
Pose InMachineFrame(const Env& env, const Eigen::Vector3d& p_M) {
  const Pose X_WM = env.ObjectPose_W("coffee_machine");
  return At(X_WM.p + X_WM.q * p_M, TopDownGrasp(X_WM.q * Eigen::Vector3d::UnitX(), env.EefPose_W().q));
}

}  // namespace

std::vector<Phase> CoffeePlan(const Style& style) {
  Style st = style;
  st.open = -0.7;  // the pod is 48.6 mm wide: open to about 68 mm
  std::vector<Phase> plan;
  // The machine stands just below the hand's start: rise first so the hand clears its top.
  auto rise = std::make_shared<Pose>();
  plan.push_back({"rise", [=](const Env&) { return *rise; }, st.open, 0.01, 0.2, 0, 20, 1.0, [=](const Env& env) {
                    *rise = env.EefPose_W();
                    rise->p.z() = std::max(rise->p.z(), kTableTop_m + 0.33);
                  }});
  // Grasp the pod's upper part, fingers across the machine front so they clear the holder later.
  const double grasp_above_center_m = kCoffeePodHalfHeight_m - 0.012;
  AddPick(plan, "coffee_pod", grasp_above_center_m, kTableTop_m + 0.30, st, [](const Env& env) {
    const Pose X_WM = env.ObjectPose_W("coffee_machine");
    return TopDownGrasp(X_WM.q * Eigen::Vector3d::UnitX(), env.EefPose_W().q);
  });
  // Lower the pod partly into the holder (the fingertips stay above the rim) and let it drop in.
  AddPlace(plan, "coffee_pod",
           [](const Env& env) {
             const Pose X_WM = env.ObjectPose_W("coffee_machine");
             Eigen::Vector3d p = CoffeeHolderCenter_W(X_WM);
             p.z() = X_WM.p.z() + 0.207;
             return PlaceGoal{p, 0.0};
           },
           0.08, st, 0.0015);
  // Close the lid: from behind it, push it past upright, then press it down.
  plan.push_back({"lid_behind_high", [](const Env& env) { return InMachineFrame(env, {0, -0.04, 0.31}); }, kClose,
                  0.01, 0.1, 0, 60});
  plan.push_back({"lid_behind", [](const Env& env) { return InMachineFrame(env, {0, -0.04, 0.255}); }, kClose, 0.006,
                  0.08, 0, 40});
  plan.push_back({"lid_push", [](const Env& env) { return InMachineFrame(env, {0, 0.10, 0.255}); }, kClose, 0.008,
                  0.08, 0, 80, 0.6});
  plan.push_back({"lid_press", [](const Env& env) { return InMachineFrame(env, {0, 0.11, 0.232}); }, kClose, 0.004,
                  0.08, 4, 60, 0.6});
  return plan;
}

}  // namespace flare::sim
