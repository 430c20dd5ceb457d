// Success checks, subtask termination signals and OOD predicates of each task kind, written
// against a small query interface so they can be tested on constructed scenes without MuJoCo.
#pragma once

#include <map>
#include <string>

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
};

// Tilt of a body's z axis from world up, radians.
double TiltFromUp_rad(const Pose& X_WB);
// Smallest tilt of any of a box's face normals from world up (0 when it rests flat on any face).
double BoxTiltFromFlat_rad(const Pose& X_WB);

bool TaskSuccess(TaskKind kind, const SceneQuery& scene);
std::map<std::string, int> TaskSubtaskSignals(TaskKind kind, const SceneQuery& scene);
std::map<std::string, bool> TaskOodPredicates(TaskKind kind, const SceneQuery& scene);

// Coffee helpers, shared with the expert: is the pod seated in the holder?
bool CoffeePodSeated(const SceneQuery& scene);
Eigen::Vector3d CoffeeHolderCenter_W(const Pose& X_W_machine);
Eigen::Vector3d TripodRingCenter_W(const Pose& X_W_tripod);
Eigen::Vector3d NeedleShaftCenter_W(const Pose& X_W_needle);

}  // namespace flare::sim
