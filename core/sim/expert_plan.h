// Internal building blocks of the scripted experts: phases, per-episode style, and the pick and
// place primitives every task's plan is made of. Each task's plan lives in its own file.
#pragma once

#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "core/sim/env.h"
#include "core/sim/expert.h"

namespace flare::sim {

inline constexpr double kOpen = -1.0, kClose = 1.0;

// One step of the plan: where the grip site should go, what the gripper does, and when it is done.
struct Phase {
  std::string name;
  std::function<Pose(const Env&)> target;
  double gripper = kOpen;
  double pos_tol_m = 0.004;
  double rot_tol_rad = 0.05;
  int min_steps = 0;
  int max_steps = 60;
  double gain = 1.0;
  std::function<void(const Env&)> on_enter;  // records measurements the later phases use
  // While set, the phase needs `hold_object` in the hand; if the grasp is lost the plan goes back
  // to phase `retry_from` (a fresh pick), at most kMaxRegrasps times per episode.
  std::string hold_object;
  int retry_from = -1;
  // Checked when the phase ends: false sends the plan back to `retry_from` (same budget).
  std::function<bool(const Env&)> verify;
  // When set and true (after min_steps), the phase is done whatever the distance to its target: a
  // state the next phase starts from that the scene shows (an object come to rest, say), so a
  // policy learning from the demos sees why the expert moved on.
  std::function<bool(const Env&)> done;
  // When set and true as the phase is entered, the phase is passed over: a stage of the plan the
  // scene does not need (a pod already standing needs no standing up).
  std::function<bool(const Env&)> skip;
};

// Adds a check that what the plan just did holds (for example the pod sits in its holder); if it
// does not, the plan goes back to the phase named `retry_phase`.
void AddVerify(std::vector<Phase>& plan, const std::string& retry_phase, std::function<bool(const Env&)> ok);

inline constexpr int kMaxRegrasps = 2;

// Per-episode variation drawn from the seed.
struct Style {
  double open = -0.4;  // gripper command while open: a partial opening clears neighbours better
  bool travel_high = false;  // approach at the current height until above the object (crowded scenes)
  double speed = 1.0;
  double hover_m = 0.08;
  int pause_steps = 4;
  double grasp_dz_m = 0.0;
};

// Where the held object should go: position and the yaw correction still to apply.
struct PlaceGoal {
  Eigen::Vector3d p_WO;
  double yaw_error_rad = 0;
};

Style DrawStyle(std::mt19937_64& rng);
Eigen::Vector3d Horizontal(const Eigen::Vector3d& v);
Pose At(const Eigen::Vector3d& p, const Eigen::Quaterniond& q);
double YawOf(const Eigen::Quaterniond& q);
// The yaw in {reference + offset + k * period} nearest to `current`.
double NearestSymmetricYaw(double reference, double offset, double period, double current);
// Top-down grasp across one of a box's horizontal axes (see expert.cc for the choice).
Eigen::Quaterniond GraspAboutBoxAxes(const Env& env, const std::string& object);
Pose CarryTargetYaw(const Env& env, const std::string& object, const Eigen::Vector3d& p_WO_target,
                    double yaw_error_rad);
// Pick `object` from the top: hover, descend to `grasp_height_m` above its frame (to within
// `descend_tol_m`), close, lift.
void AddPick(std::vector<Phase>& plan, const std::string& object, double grasp_height_m, double lift_z_m,
             const Style& st, std::function<Eigen::Quaterniond(const Env&)> grasp_q, double descend_tol_m = 0.004);
// How a place lowers the held object onto its goal (see AddPlace).
struct LowerStyle {
  double press_m = 0.0;             // the lowering target lies this far below the goal
  double done_below_goal_m = 0.0;   // lowering ends when the object is this far below the goal
  bool no_rise_in_align = false;    // the align phase holds an overshot height instead of climbing
  bool settle_before_release = false;  // hold still, closed, for the pause before letting go
};
// Place the held object: carry above the goal, align there, lower, release, retreat.
void AddPlace(std::vector<Phase>& plan, const std::string& object, std::function<PlaceGoal(const Env&)> goal,
              double above_m, const Style& st, double pos_tol_m = 0.003, LowerStyle lower = {});

std::vector<Phase> StackPlan(const TaskSpec& spec, const Style& st);
std::vector<Phase> CoffeePlan(const TaskSpec& spec, const Style& st);
std::vector<Phase> ThreadingPlan(const Style& st);
// The reset expert of spec.reset_skill (see expert_reset.cc); empty for a skill without one.
std::vector<Phase> ResetPlan(const TaskSpec& spec, const Style& st);
// ThreePieceAssembly has its own phase machine (retries need branches); see expert_assembly.cc.
std::unique_ptr<ScriptedExpert> MakeThreePieceExpert(const Style& st);

}  // namespace flare::sim
