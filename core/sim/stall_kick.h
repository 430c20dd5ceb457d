// A run-time perturbation that breaks the fixed points of a deterministic policy. Not part of
// FLARE's method: the retry data teach a policy to return from a displaced hand to the task, but a
// regression policy can also settle where its own action no longer moves the hand (fingers resting
// on a cube's top, a cube held on the stack and never let go; docs/policy.md), and then nothing
// displaces it. A stall kick does: once the hand has held still long enough, it is driven a short
// way off with the gripper open, and the policy plans again from there. No MuJoCo here.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "core/common/pose.h"
#include "core/sim/types.h"

namespace flare::sim {

struct StallKick {
  // Control steps the hand must have held still (robot0_eef_still_steps) before a kick; 0: off.
  // The scripted experts hold still at most 6 steps before they close or let go.
  int still_steps = 0;
  double distance_m = 0.08;  // how far the kick drives the grip site, in (0, 0.5] m
  double gripper = -1;       // the gripper command during the kick: -1 open ... +1 closed
  int max_steps = 20;        // control steps a kick may take before the policy plans again
  int max_kicks = 3;         // kicks per episode

  bool enabled() const { return still_steps > 0; }
};

// INVALID_ARGUMENT naming the field out of range.
absl::Status ValidateStallKick(const StallKick& kick);
// "STILL_STEPS[:DISTANCE_M[:GRIPPER]]", e.g. "30" or "30:0.08:-1"; the rest keeps its defaults.
// INVALID_ARGUMENT naming the text and what is wrong with it.
absl::StatusOr<StallKick> ParseStallKick(const std::string& text);

// Whether a kick is due: enabled, kicks left, and the observation's still count at the threshold.
bool StallKickDue(const StallKick& kick, const Observation& obs, int kicks_so_far);

// The pose kick number `kick_index` (0-based) of the episode seeded `episode_seed` drives the hand
// to: `distance_m` from X_WE along a direction uniform on the upper half sphere (never into the
// table), orientation kept. The same for the same (seed, index) wherever it runs.
Pose StallKickTarget(const Pose& X_WE, double distance_m, uint64_t episode_seed, int kick_index);

// The action of a kick's next control step from the hand at X_WE toward X_WT (the gripper at
// kick.gripper); nullopt once the grip site is within 1 cm of X_WT.
std::optional<Action> StallKickAction(const StallKick& kick, const Pose& X_WE, const Pose& X_WT);

// The grip site's pose from an observation's robot0_eef_pos and robot0_eef_quat (x, y, z, w).
absl::StatusOr<Pose> EefPoseOfObservation(const Observation& obs);

}  // namespace flare::sim
