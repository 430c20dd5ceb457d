// Reset pipeline stages 3 and 4 inside the simulator: cutting a failure asset out of a scene, and
// building new failure scenes around one. Internal to flare_sim and core/reset (uses ObjectInfo).
//
// A valid placement of the group (stage 4): every member lies on the table (its horizontal radius
// inside the table's edge) and within the arm's reach (InReach_W), and no member overlaps an
// object outside the group (the task's rule: horizontal distance > sum of horizontal radii).
// Members keep their poses relative to each other exactly. The rest of the scene is sampled with
// the task's own placement ranges under the same overlap rule.
#pragma once

#include <random>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/sim/env.h"
#include "core/sim/failure_asset.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_spec.h"

namespace flare::sim {

// Where the group frame's origin is drawn from (world, metres; yaw uniform in [0, 2 pi)).
inline constexpr double kGroupX_m[2] = {-0.25, 0.18};
inline constexpr double kGroupY_m[2] = {-0.30, 0.30};
inline constexpr int kGroupTries = 500;
// A "task_range" skill's own object found standing upright (a pod dropped mid-carry) is a failure
// by where it stands, not how: its scenes put it outside the task's range (beyond
// kTaskRangeMargin_m, task_logic.h) and at most this far outside it along x and y, where slips and
// drops leave it.
inline constexpr double kMisplacedReach_m = 0.20;
inline constexpr int kObjectTries = 200;

// Stage 4: a failure scene for `asset` (a "task_range" skill's group within the task's range for
// its anchor; its own object standing upright outside it, see kMisplacedReach_m).
// FAILED_PRECONDITION when no valid placement was found
// in kGroupTries group draws (the message names the asset's skill and the obstacle);
// INVALID_ARGUMENT when a member is not one of `objects`.
absl::StatusOr<SceneLayout> SampleFailureLayout(const TaskSpec& spec, const std::vector<ObjectInfo>& objects,
                                                const FailureAsset& asset, std::mt19937_64& rng);

// Whether the placed group in `layout` is valid as described above (used by tests and the sampler).
bool GroupPlacementValid(const std::vector<ObjectInfo>& objects, const FailureAsset& asset, const SceneLayout& layout);

// Stage 3: the asset of `group` (anchor first) in the env's current state. Records the coffee
// lid's hinge when the machine is a member, and where G stands in the world (X_WG_failure).
// FAILED_PRECONDITION when a member is in the gripper or the anchor is not near the table (more
// than 0.25 m above it or off its edge): such a state is not a resting failure. INVALID_ARGUMENT for an empty group or an unknown member.
absl::StatusOr<FailureAsset> ExtractFailureAsset(const Env& env, const std::string& skill,
                                                 const std::vector<std::string>& group,
                                                 const std::string& source_json = "{}");

}  // namespace flare::sim
