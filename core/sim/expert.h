// Scripted experts: privileged-state waypoint planners that stand in for the paper's human
// demonstrators. Every target is recomputed from the measured scene at each step (closed loop),
// and each episode draws its own speed, heights and pauses from its seed so demos differ.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/common/pose.h"
#include "core/sim/env.h"

namespace flare::sim {

class ScriptedExpert {
 public:
  static absl::StatusOr<std::unique_ptr<ScriptedExpert>> Create(const TaskSpec& spec, uint64_t seed);
  virtual ~ScriptedExpert() = default;

  // The next action for the current scene; call once per control step.
  virtual Action Act(const Env& env) = 0;
  virtual bool Finished() const = 0;
  virtual std::string PhaseName() const = 0;
};

// The action that moves the grip site from X_WE toward X_WT in one step (MimicGen's rule:
// clip((target - current) / output_max, -1, 1)), with the gripper command appended.
Action ActionToward(const Pose& X_WE, const Pose& X_WT, double gripper, double gain = 1.0);

// A top-down grasp orientation (grip site z pointing down) whose finger axis lies along the
// horizontal direction `finger_axis_W` or its opposite, whichever is nearer to `X_WE_now`.
Eigen::Quaterniond TopDownGrasp(const Eigen::Vector3d& finger_axis_W, const Eigen::Quaterniond& q_WE_now);

struct ExpertEpisode {
  bool success = false;
  int steps = 0;
};

// Runs one expert episode from the env's current (already reset) state. `on_step` sees the
// observation before each action, the action and the step result.
using ExpertStepFn = std::function<void(const Observation& obs, const Action& action, const StepResult& result)>;
absl::StatusOr<ExpertEpisode> RunExpertEpisode(Env& env, ScriptedExpert& expert, const ExpertStepFn& on_step = {},
                                               bool with_images = false);

}  // namespace flare::sim
