// Success checks, subtask termination signals and OOD predicates of each task kind, written
// against a small query interface so they can be tested on constructed scenes without MuJoCo.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "core/common/pose.h"
#include "core/sim/task_spec.h"

namespace flare::sim {

class SceneQuery {
 public:
  virtual ~SceneQuery() = default;
  virtual Pose ObjectPose_W(const std::string& object) const = 0;
  virtual Pose InitialObjectPose_W(const std::string& object) const = 0;
  virtual bool IsGrasping(const std::string& object) const = 0;
  virtual bool InContact(const std::string& a, const std::string& b) const = 0;
  virtual double LidAngle_rad() const = 0;
  // The object moves slower than kAtRestSpeed_mps and turns slower than kAtRestTurn_radps.
  virtual bool AtRest(const std::string& object) const = 0;
};

inline constexpr double kAtRestSpeed_mps = 0.05;
inline constexpr double kAtRestTurn_radps = 1.0;

// Tilt of a body's z axis from world up, radians.
double TiltFromUp_rad(const Pose& X_WB);
// Tilt of a body's z axis from the vertical line, either way up (the pod is a plain cylinder, so it
// stands on either end), radians in [0, pi/2].
double AxisTiltFromVertical_rad(const Pose& X_WB);
// Smallest tilt of any of a box's face normals from world up (0 when it rests flat on any face).
double BoxTiltFromFlat_rad(const Pose& X_WB);

bool TaskSuccess(TaskKind kind, const SceneQuery& scene);

// Within the arm's reach for a top-down grasp: at most kReachRadius_m horizontally from the robot
// base, not behind x = -0.30 m (under the arm), and on the table.
inline constexpr double kReachRadius_m = 0.74;
bool InReach_W(const Eigen::Vector3d& p_W);
// Success of a reset skill (TaskSpec::reset_skills[].object), each in its own words:
//   coffee_pod          the pod stands upright (< 15 deg) on the table, within reach, not held,
//                       touching neither the machine nor the gripper's hold;
//   coffee_machine_lid  the lid is open past 100 degrees;
//   cubeC               the blue cube lies flat (< 10 deg) on the table, within reach, not held;
//   tripod              the tripod stands upright (< 10 deg) on the table, within reach, not held;
//   piece_1             the T-block stands upright on the table clear of the base, within reach, not held;
//   piece_2             the U-block stands upright on the table touching neither the base nor the
//                       T-block, within reach, not held.
// False for a skill the kind does not have. Env::ResetSkillSuccess adds the skill's
// hand_home_tol_m (the hand back home), which is a property of the skill's config, not of the object.
bool ResetSkillSuccess(TaskKind kind, const std::string& skill, const SceneQuery& scene);
// The hand is back home after a reset (ResetSkill::hand_home_tol_m): the grip site within `tol_m`
// of the home grip site `X_WH` (Env::HomeEefPose_W) and turned at most 20 degrees from it, where
// every task demo starts; a hand left above the object, or pointing sideways after turning it, is
// a start the task policy mostly fails from.
bool HandAtHome(const Pose& X_WE, const Pose& X_WH, double tol_m);
// Termination signals of a reset skill's subtasks: "grasp" (its anchor is held).
std::map<std::string, int> ResetSkillSubtaskSignals(const TaskSpec& spec, const SceneQuery& scene);
std::map<std::string, int> TaskSubtaskSignals(TaskKind kind, const SceneQuery& scene);
// The failure states a reset skill answers. Each one about a free object (tilted, toppled, jammed,
// knocked over, misplaced, a lid shut on an unseated pod) holds only once that object rests
// (SceneQuery::AtRest): a transient on the way to a good state is no failure. `placement` (the
// task's placement ranges, TaskSpec::placement) adds the predicates about where the task puts an
// object: "pod_out_of_range" (coffee), the pod standing upright on the table top (within its
// edges), not held, at rest, farther than kTaskRangeMargin_m outside the task's range for it,
// where the task's policy never learned to pick it (a pod dropped mid-carry mostly lands so).
std::map<std::string, bool> TaskOodPredicates(TaskKind kind, const SceneQuery& scene,
                                              const std::vector<PlacementRange>& placement = {});
// How far outside the task's placement range an object may stand and still count as in it: a
// "task_range" reset skill is done within it (Env::ResetSkillSuccess), and pod_out_of_range holds
// beyond it.
inline constexpr double kTaskRangeMargin_m = 0.02;
bool InTaskRange(const PlacementRange& range, const Eigen::Vector3d& p_W, double margin_m = kTaskRangeMargin_m);

// Coffee helpers, shared with the expert: is the pod seated in the holder?
bool CoffeePodSeated(const SceneQuery& scene);
Eigen::Vector3d CoffeeHolderCenter_W(const Pose& X_W_machine);
Eigen::Vector3d TripodRingCenter_W(const Pose& X_W_tripod);
Eigen::Vector3d NeedleShaftCenter_W(const Pose& X_W_needle);

}  // namespace flare::sim
