// One simulated FLARE task environment: a MuJoCo model of the Panda and the task's objects,
// the OSC_POSE controller, observations, success checks, predicates, state and faults.
// MuJoCo stays behind the pointer-to-implementation so this header is cheap to include.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/common/pose.h"
#include "core/sim/task_spec.h"
#include "core/sim/types.h"

namespace flare::sim {

// A scene to start from: every free object's pose and internal joints (e.g. the coffee lid's
// hinge, "coffee_lid_hinge"); see core/sim/failure_scene.h.
struct SceneLayout {
  std::map<std::string, Pose> X_WO;
  std::map<std::string, double> joints_rad;
};

// The grip site with the arm at its home joints (kPandaQ0_rad), the same in every task (the arm's
// base does not move): from a model of the arm alone, built once, so that needing it (the oracle's
// hand-back) costs no task scene. Env::HomeEefPose_W is the same pose.
absl::StatusOr<Pose> RobotHomeEefPose_W();

struct EnvOptions {
  int image_width_px = 84;
  int image_height_px = 84;
  bool render_images = false;  // include camera images in observations
  // Replaces the generated MJCF (for tests of load errors); empty uses the task's model.
  std::string model_xml_override;
};

class Env {
 public:
  // Builds the task's model and loads it; MuJoCo's own message on an MJCF that does not load.
  static absl::StatusOr<std::unique_ptr<Env>> Create(const TaskSpec& spec, const EnvOptions& options = {});
  ~Env();
  Env(const Env&) = delete;
  Env& operator=(const Env&) = delete;

  // Samples a new initial scene for `seed` (joint noise, object placements) and settles it. On a
  // reset skill's environment (TaskSpec::reset_skill) the scene is a failure scene: one of the
  // spec's failure assets placed at a random valid pose (FAILED_PRECONDITION without assets);
  // a scene that already meets the skill's success condition once settled is drawn again. When
  // the asset records the failure's hand, a share of the scenes (ResetSkill::hand_start_prob)
  // then drive the hand there, relative to the group; one the hand disturbs out of failing is
  // drawn again.
  absl::Status Reset(uint64_t seed);
  // Starts from `layout` (joint noise from `seed`) and settles it as Reset does. INVALID_ARGUMENT
  // for a layout that misses an object, names an unknown object or joint, or is not finite.
  absl::Status ResetToLayout(uint64_t seed, const SceneLayout& layout);
  // One 20 Hz control step (25 physics steps). INVALID_ARGUMENT on NaN/inf or |a| > 1 + 1e-6.
  absl::StatusOr<StepResult> Step(const Action& action);

  Observation Observe(bool with_images) const;
  absl::StatusOr<Image> Render(const std::string& camera, int width_px, int height_px) const;

  // Full state for exact continuation: restoring it and replaying the same actions reproduces
  // the trajectory bit for bit. Layout: [time, qpos, qvel, act, qacc_warmstart, ctrl, step].
  std::vector<double> GetState() const;
  absl::Status SetState(const std::vector<double>& state);
  int StateSize() const;
  // robomimic's flattened state [time, qpos, qvel].
  std::vector<double> GetFlatState() const;
  // Sets [time, qpos, qvel] (the rest is zeroed) and recomputes derived quantities.
  absl::Status SetFlatState(const std::vector<double>& flat_state);
  // Moves the arm to its home pose (the joint noise of Reset(seed)), fingers open and at rest,
  // then lets the scene settle for 0.2 s; the objects keep their state. For starting a skill from
  // a restored failure state without the arm pose that state came with.
  absl::Status HomeArm(uint64_t seed);

  absl::Status InjectFault(const Fault& fault);

  bool Success() const;
  // Subtask termination signals (MimicGen's subtask_term_signals), 0/1.
  std::map<std::string, int> SubtaskSignals() const;
  // Out-of-distribution predicates per resettable object, e.g. "pod_toppled".
  std::map<std::string, bool> OodPredicates() const;

  // Privileged state used by experts, oracle and augmentation.
  Pose EefPose_W() const;
  // The grip site with the arm at its home joints (no seed noise): where every episode starts.
  Pose HomeEefPose_W() const;
  Pose ObjectPose_W(const std::string& object) const;
  std::vector<std::string> ObjectNames() const;
  double GripperOpening_m() const;
  bool IsGrasping(const std::string& object) const;
  // The free objects out of the hand that are still moving (not at rest: kAtRestSpeed_mps,
  // kAtRestTurn_radps), in ObjectNames() order.
  std::vector<std::string> LooseMovingObjects() const;
  // Whether two free objects touch (any contact between their bodies).
  bool InContact(const std::string& a, const std::string& b) const;
  double LidAngle_rad() const;  // coffee only; 0 elsewhere
  // Physics steps since the last Reset at which MuJoCo ran out of room for contacts or constraint
  // rows and dropped some (the model's nconmax / njmax): 0 in a sound scene.
  int PhysicsOverflows() const;
  // Placement facts of a free object (0 for an unknown one): the radius used for overlap
  // rejection and the height of its frame above the table when resting upright.
  double HorizontalRadius_m(const std::string& object) const;
  double RestHeight_m(const std::string& object) const;
  // The condition of the spec's reset skill, with the hand back home (HandAtHome) when the skill sets hand_home_tol_m
  // (false on a task's own environment).
  bool ResetSkillSuccess() const;

  const TaskSpec& spec() const;
  const std::string& model_xml() const;
  int step_count() const;
  double time_s() const;
  int nq() const;
  int nv() const;

  // For the benchmark: while `log` is set, every physics substep appends the nu controls it
  // applied; ReplayPhysicsOnly then runs bare mj_step calls with exactly those controls, so the
  // controller's cost can be compared with physics on the same trajectory.
  void SetControlLog(std::vector<double>* log);
  void ReplayPhysicsOnly(const std::vector<double>& control_log);

 private:
  struct Impl;
  explicit Env(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The most control steps a scene is settled for (below).
inline constexpr int kMaxSettleSteps = 60;

// Holds the arm still with the gripper open and steps until no object moves (0.5 mm and 0.3
// degrees in a step) or `max_steps` pass; returns the steps taken before the still one. Stage 3
// settles a mined failure so, and a reset skill started from a mined state may be
// (reset::DemoOptions::start_states, policy::RolloutOptions::settle_start).
absl::StatusOr<int> SettleWithArmHeld(Env& env, int max_steps = kMaxSettleSteps);

}  // namespace flare::sim
