// MimicGen-style trajectory composition with FLARE's perturbation & bridging (the "Retry" half
// of the paper): source segments are re-targeted to a new scene object-centrically, joined by
// interpolated motions, executed through the OSC_POSE controller with action noise, and kept
// only when the task's success check holds.
//
// Per attempt (all randomness from one seed, see AttemptSeed):
//   1. reset the scene; draw the boundary offsets; pick a source demo (one for the episode when
//      the task says "random", per subtask among the k nearest object poses when "nearest");
//   2. for every subtask i (the start of the episode is junction 0):
//        perturbation d^A (when enabled): move to a random pose within max_rot and max_trans of
//          the current pose, clamped to the workspace box; labelled kPerturbation, train_mask 0;
//        bridging d^B: linear + shortest-arc SLERP from the current pose to the first target of
//          the re-targeted segment at the bridging speed, then settle on it; kBridging, mask 1;
//          (without perturbation this is MimicGen's fixed 5-step interpolation);
//        the segment: T_obj_now * inverse(T_obj_src) * T_target_src per step; kTask, mask 1;
//   3. success at any step ends the attempt as a success.
// Gripper commands come from the source step being replayed; during perturbation and bridging the
// last command is held, so a grasped object stays in the hand.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/augment/source.h"
#include "core/common/pose.h"
#include "core/data/episode.h"

namespace flare::sim {
class Env;
}

namespace flare::augment {

// Axis-aligned box, world frame, that perturbation targets are clamped into: in front of the
// robot, within the Panda's comfortable reach, and above the table (top at z = 0.8 m) with room
// for a held object.
struct Workspace {
  Eigen::Vector3d lo_W_m{-0.30, -0.30, 0.88};
  Eigen::Vector3d hi_W_m{0.20, 0.30, 1.20};
};

struct AugmentOptions {
  bool perturb = true;
  // Not in FLARE's description (1 by default: every junction): the chance that a junction between
  // subtasks gets perturbation & bridging; the others get MimicGen's interpolation. With 1, the
  // states right after a subtask only ever lead into a (masked) perturbation, so the data never
  // shows the plain way on to the next subtask (docs/augmentation.md).
  double perturb_probability = 1.0;
  double max_rot_deg = 45.0;  // perturbation's maximum rotation r, in (0, 180]
  double max_trans_m = 0.5;   // perturbation's maximum translation t, in (0, 1]
  Workspace workspace;
  double action_noise = 0.05;  // std of the Gaussian noise added to the 6 pose dims of each action
  int interpolation_steps = 5;  // MimicGen's interpolation between segments (no perturbation)
  // Speed of perturbation and bridging waypoints per 20 Hz control step: 0.2 m/s and 2 rad/s, below
  // the OSC's top speed at saturated actions (kp = 150, critical damping: 0.31 m/s, 3.1 rad/s) so the
  // arm tracks the path.
  double path_step_m = 0.01;
  double path_step_rad = 0.1;
  // Bridging ends by holding the segment's first pose until the arm is within these tolerances
  // (or for at most settle_max_steps), so the task segment starts where the source's did.
  double settle_pos_tol_m = 0.01;
  double settle_rot_tol_rad = 0.0873;  // 5 degrees
  int settle_max_steps = 15;
  // After the last target, the last one is held this many steps while success is checked.
  int tail_steps = 10;
  // Attempts longer than this many control steps fail (0: three times the task horizon).
  int max_steps = 0;
  bool images = false;  // render both cameras into the observations
  // Not in MimicGen (off by default): when a segment starts with the previous subtask's object in
  // the hand, also correct for how that object sits in the hand: targets are right-multiplied by
  // X_EO_src * inverse(X_EO_now) (X_EO: the held object in the grip-site frame), so the held object,
  // rather than the hand, follows the source's path relative to the reference object.
  bool held_object_correction = false;
  // Not in MimicGen (off by default; implies the correction): make the correction again at every
  // step of the segment from the source's and the current hand-object poses at that step, so the
  // held object keeps to the source's path even when it turns or slips in the fingers on the way
  // (a pod tipping against the holder's rim).
  bool held_object_tracking = false;
  // Not in MimicGen (off by default): the action noise still perturbs the executed actions, but the
  // recorded action is the noise-free one (DART's labelling): the states still show the drift the
  // noise causes, and the labels show the correction without the noise itself. The recorded actions
  // then no longer replay the recorded states exactly (the states are stored, so replay by state).
  bool clean_action_labels = false;
  // Not in FLARE (0 by default): the chance that, at a junction where the previous subtask's object
  // is in the hand, the hand lets it go and picks it up again. The drop is masked like a
  // perturbation: the hand carries the object to a random pose (as d^A, within r and t and the
  // workspace, so above the table), the gripper opens for drop_open_steps with the hand still (as
  // `--fault drop` does), then closes again for drop_closed_steps on nothing (a policy that still
  // commands the grasp); then the previous subtask is done again from where the object came to rest (bridging
  // at the path speed with the gripper open, then its segment re-targeted to the object's new
  // pose), and the junction goes on as usual. At most one drop per attempt. Without it the data
  // never shows a closed, empty hand (docs/augmentation.md).
  double drop_probability = 0.0;
  int drop_open_steps = 10;
  int drop_closed_steps = 10;
  // Not in FLARE (0 by default): the chance that a grasp misses. Where the source's gripper first
  // closes in a segment, the hand is instead carried miss_min_m..miss_max_m sideways (a uniform
  // horizontal direction; up miss_lift_m, across, down again) with the fingers open and closes there for miss_closed_steps, on
  // nothing or on the object's edge (both masked, like a perturbation); then, as training targets,
  // it opens in place for miss_open_steps and the subtask is done again from its start (bridging
  // at the path speed, its segment re-targeted to where the object is now). At most one miss per
  // attempt, never in the same attempt as a drop. A push while the fingers close leaves exactly
  // this: a closed hand beside the object, which no other data show (docs/augmentation.md).
  double miss_probability = 0.0;
  double miss_min_m = 0.03;
  double miss_max_m = 0.10;
  double miss_lift_m = 0.06;  // how far the hand rises before it moves sideways (and comes down again)
  int miss_closed_steps = 10;
  int miss_open_steps = 8;
  // Not in FLARE (0 by default): the chance that a segment is interrupted by a push. At a step
  // drawn uniformly within the segment the hand is carried push_min_m..push_max_m along a uniform
  // direction on the upper half sphere, the gripper as it was (masked, like a perturbation), and
  // then brought back to that step's target at the path speed (bridging, a training target) and
  // the segment goes on from there. FLARE perturbs only at the junctions between subtasks; a push
  // fault lands anywhere in a subtask, where the junction data show no way back (docs/augmentation.md).
  double push_probability = 0.0;
  double push_min_m = 0.05;
  double push_max_m = 0.10;
};

// INVALID_ARGUMENT naming the field for r outside (0, 180] degrees, t outside (0, 1] m, negative
// noise, path steps <= 0, an empty workspace box, and so on.
absl::Status ValidateOptions(const AugmentOptions& options);

// ---- building blocks (exposed for tests) ---------------------------------------------------

// The seed of attempt `index` of a run seeded with `seed` (SplitMix64 of both): attempts are
// independent of the order and the thread in which they run.
uint64_t AttemptSeed(uint64_t seed, int64_t index);

// A random pose within `max_rot_rad` (rotation angle, uniform) and `max_trans_m` (uniform
// direction, uniform distance) of X_WE, its position then clamped into the box spanned by the
// workspace and X_WE's own position (so the clamped pose never lies farther than the bound).
Pose SamplePerturbation(const Pose& X_WE, double max_rot_rad, double max_trans_m, const Workspace& ws,
                        std::mt19937_64& rng);

// Waypoints from X_from (excluded) to X_to (included, exactly), linear in position and SLERP on
// the shortest arc in rotation, with at most step_m and step_rad between consecutive waypoints
// (at least one waypoint).
std::vector<Pose> PathBetween(const Pose& X_from, const Pose& X_to, double step_m, double step_rad);
// `n` waypoints from X_from (excluded) to X_to (included): MimicGen's fixed interpolation.
std::vector<Pose> InterpolateSteps(const Pose& X_from, const Pose& X_to, int n);

// Re-targets source target poses to an object's new pose: X_W_obj_now * inverse(X_W_obj_src) * X_W_target.
std::vector<Pose> TransformSegment(const std::vector<Pose>& X_W_targets_src, const Pose& X_W_obj_src,
                                   const Pose& X_W_obj_now);

// The copy of X_W_obj turned about its own z axis by a multiple of `period_rad` whose rotation is
// nearest X_W_ref's: an object with that symmetry looks the same in either frame. period_rad <= 0
// returns X_W_obj unchanged.
Pose NearestSymmetricFrame(const Pose& X_W_obj, const Pose& X_W_ref, double period_rad);

// The right-multiplied correction of the held-object option: X_EO_src * inverse(X_EO_now), with
// X_EO = inverse(X_WE) * X_WO the held object in the grip-site frame. A hand at X_WE_src * correction
// holds the object (as it sits now) at the pose it had in the source.
Pose HeldObjectCorrection(const Pose& X_WE_src, const Pose& X_WO_src, const Pose& X_WE_now, const Pose& X_WO_now);

// MimicGen's pose distance for source selection: position distance (m) + rotation angle (rad).
double PoseDistance(const Pose& a, const Pose& b);

// ---- one attempt -----------------------------------------------------------------------------

struct AttemptResult {
  int64_t index = 0;
  bool success = false;
  std::string failure;  // why a failed attempt failed ("no success", "too long", "sim: ...")
  data::EpisodeRecord record;  // the executed episode (success or not)
  int perturbation_steps = 0, bridging_steps = 0, task_steps = 0;
  int held_object_corrections = 0;  // segments re-targeted with the held-object correction
  int drops = 0;                     // held objects let go and picked up again (drop_probability)
  int misses = 0;                    // grasps closed beside the object and done again (miss_probability)
  int pushes = 0;                    // segments interrupted by a push and resumed (push_probability)
  // Perturbation targets drawn, with the poses they were drawn from (for tests of the bounds).
  std::vector<std::pair<Pose, Pose>> perturbations;
  // Per junction: the first target of the segment, the last waypoint the bridging commanded, and
  // the measured pose of the arm when the segment began.
  struct BridgeEnd {
    Pose segment_start_W, last_waypoint_W, reached_W;
  };
  std::vector<BridgeEnd> bridge_ends;
};

class Generator {
 public:
  // Builds an Env for the source's task. INVALID_ARGUMENT for bad options or an empty source.
  static absl::StatusOr<std::unique_ptr<Generator>> Create(const SourceSet& source, const AugmentOptions& options);
  ~Generator();
  Generator(const Generator&) = delete;
  Generator& operator=(const Generator&) = delete;

  // Runs attempt `index` of a run seeded with `seed`. A failed attempt is an OK status with
  // success = false; a non-OK status means the generator itself cannot work (scene reset failed).
  absl::StatusOr<AttemptResult> Attempt(uint64_t seed, int64_t index);

 private:
  Generator(const SourceSet& source, const AugmentOptions& options, std::unique_ptr<sim::Env> env);
  const SourceSet& source_;
  AugmentOptions options_;
  std::unique_ptr<sim::Env> env_;
};

// ---- a whole run -----------------------------------------------------------------------------

struct GenerateConfig {
  std::string out_path;  // empty: count only, write nothing
  bool overwrite = false;
  int num_demos = 0;     // stop after this many successes (0: run exactly max_attempts attempts)
  int64_t max_attempts = 0;  // 0: 20 * num_demos + 100
  int workers = 1;
  uint64_t seed = 0;
  AugmentOptions options;
};

struct GenerateSummary {
  int64_t attempts = 0;   // attempts 0 .. attempts-1 were consumed, in index order
  int64_t successes = 0;  // demos written
  double wall_s = 0;
  int64_t steps = 0;      // control steps simulated over the consumed attempts
  std::map<std::string, int64_t> failures;  // failure reason -> count
  int64_t drops_kept = 0;                     // written demos with a drop and re-grasp (drop_probability)
  int64_t misses_kept = 0;                    // written demos with a missed grasp done again (miss_probability)
  int64_t pushes_kept = 0;                    // mid-segment pushes in the written demos (push_probability)
  double efficiency() const { return attempts > 0 ? static_cast<double>(successes) / attempts : 0.0; }
};

// Runs attempts 0, 1, 2, ... on `workers` threads and writes the successes in attempt order, so the
// output depends on the seed only. The output goes to a temporary file renamed at the end; nothing
// is left at out_path on any error. When the attempt budget runs out before num_demos successes,
// RESOURCE_EXHAUSTED (and no file). Errors of DatasetWriter::Create (ALREADY_EXISTS when the output
// exists and !overwrite, NOT_FOUND for a missing directory), INVALID_ARGUMENT for bad options or
// counts. `progress(attempts, successes)` is called from the calling thread after each attempt.
absl::StatusOr<GenerateSummary> Generate(const SourceSet& source, const GenerateConfig& config,
                                         const std::function<void(int64_t, int64_t)>& progress = {});

}  // namespace flare::augment
