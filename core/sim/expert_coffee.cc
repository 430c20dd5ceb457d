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

std::vector<Phase> CoffeePlan(const TaskSpec& spec, const Style& style) {
  Style st = style;
  // How closely to centre the hand over the pod before closing: a pad that lands first tips the
  // light pod and can squeeze it out. Tuned per variant by measurement over 100 seeds each (the
  // cause is a contact instability of the 9 g pod between stiff pads, sensitive to the exact
  // approach): 2.5 mm where the machine stands fixed (d0: 98%, against 82% at 1.5 mm), 1.5 mm where
  // its pose varies (d1: 95%, against 92% at 2.5 mm).
  double descend_tol_m = 0.0025;
  for (const auto& p : spec.placement) {
    if (p.object == "coffee_machine" && (p.x_max_m > p.x_min_m || p.y_max_m > p.y_min_m)) descend_tol_m = 0.0015;
  }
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
    // The pod's contact shape is a 12-sided prism: close the pads on two opposite faces (normals
    // every 30 degrees), the pair nearest to the machine's x axis. Closing on a vertex squeezes
    // the pod out of the fingers.
    const double machine_x = YawOf(env.ObjectPose_W("coffee_machine").q);
    const double face = NearestSymmetricYaw(YawOf(env.ObjectPose_W("coffee_pod").q), 0.0, M_PI / 6, machine_x);
    return TopDownGrasp(Eigen::Vector3d(std::cos(face), std::sin(face), 0.0), env.EefPose_W().q);
  }, descend_tol_m);
  // Lower the pod partly into the holder (the fingertips stay above the rim) and let it drop in.
  AddPlace(plan, "coffee_pod",
           [](const Env& env) {
             const Pose X_WM = env.ObjectPose_W("coffee_machine"), X_WP = env.ObjectPose_W("coffee_pod");
             Eigen::Vector3d p = CoffeeHolderCenter_W(X_WM);
             p.z() = X_WM.p.z() + 0.207;
             // Centre the pod's bottom, not its frame, over the holder: a pod hanging tilted in
             // the fingers would otherwise land on the rim.
             Eigen::Vector3d bottom_offset = X_WP.q * Eigen::Vector3d(0, 0, -kCoffeePodHalfHeight_m);
             bottom_offset.z() = 0.0;
             return PlaceGoal{p - bottom_offset, 0.0};
           },
           0.08, st, 0.0015, LowerStyle{0.006, 0.0});
  // Give the dropped pod time to settle, then check it: a pod left on the rim is picked up and
  // put in again.
  auto hold = std::make_shared<Pose>();
  plan.push_back({"settle_pod", [=](const Env&) { return *hold; }, st.open, 1.0, 10.0, 8, 8, 1.0,
                  [=](const Env& env) { *hold = env.EefPose_W(); }});
  AddVerify(plan, "approach_coffee_pod", [](const Env& env) {
    const Pose X_WM = env.ObjectPose_W("coffee_machine"), pod = env.ObjectPose_W("coffee_pod");
    const Eigen::Vector3d holder = CoffeeHolderCenter_W(X_WM);
    const double bottom_above_floor_m = pod.p.z() - kCoffeePodHalfHeight_m - (X_WM.p.z() + kCoffeeHolderFloorTop_m);
    return std::hypot(pod.p.x() - holder.x(), pod.p.y() - holder.y()) < 0.006 && bottom_above_floor_m < 0.008;
  });
  // Close the lid: from behind it, push it past upright, then press it down.
  // Over the open lid (its top edge is about 0.30 m up in the machine frame), then down behind it.
  plan.push_back({"lid_over", [](const Env& env) { return InMachineFrame(env, {0, 0.11, 0.37}); }, kClose, 0.015, 0.15,
                  0, 40});
  plan.push_back({"lid_behind_high", [](const Env& env) { return InMachineFrame(env, {0, -0.04, 0.37}); }, kClose,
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
