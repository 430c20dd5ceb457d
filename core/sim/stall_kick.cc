#include "core/sim/stall_kick.h"

#include <cmath>
#include <random>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "core/common/seed.h"
#include "core/sim/expert.h"
#include "core/sim/still.h"

namespace flare::sim {

absl::Status ValidateStallKick(const StallKick& k) {
  if (k.still_steps < 0) return absl::InvalidArgumentError(absl::StrCat("stall kick: still_steps ", k.still_steps, " is negative"));
  if (!(k.distance_m > 0 && k.distance_m <= 0.5)) {
    return absl::InvalidArgumentError(absl::StrCat("stall kick: distance_m ", k.distance_m, " is outside (0, 0.5]"));
  }
  if (!(k.gripper >= -1 && k.gripper <= 1)) {
    return absl::InvalidArgumentError(absl::StrCat("stall kick: gripper ", k.gripper, " is outside [-1, 1]"));
  }
  if (k.max_steps < 1) return absl::InvalidArgumentError(absl::StrCat("stall kick: max_steps ", k.max_steps, " is below 1"));
  if (k.max_kicks < 0) return absl::InvalidArgumentError(absl::StrCat("stall kick: max_kicks ", k.max_kicks, " is negative"));
  return absl::OkStatus();
}

absl::StatusOr<StallKick> ParseStallKick(const std::string& text) {
  const std::vector<std::string> parts = absl::StrSplit(text, ':');
  auto bad = [&](const std::string& why) {
    return absl::InvalidArgumentError(
        absl::StrCat("stall kick '", text, "': ", why, " (want STILL_STEPS[:DISTANCE_M[:GRIPPER]])"));
  };
  if (parts.size() > 3) return bad("more than three fields");
  StallKick k;
  if (!absl::SimpleAtoi(parts[0], &k.still_steps) || k.still_steps < 1) return bad("STILL_STEPS is not an integer >= 1");
  if (parts.size() > 1 && !absl::SimpleAtod(parts[1], &k.distance_m)) return bad("DISTANCE_M is not a number");
  if (parts.size() > 2 && !absl::SimpleAtod(parts[2], &k.gripper)) return bad("GRIPPER is not a number");
  if (absl::Status s = ValidateStallKick(k); !s.ok()) return bad(std::string(absl::StripPrefix(s.message(), "stall kick: ")));
  return k;
}

bool StallKickDue(const StallKick& kick, const Observation& obs, int kicks_so_far) {
  if (!kick.enabled() || kicks_so_far >= kick.max_kicks) return false;
  auto it = obs.low_dim.find(kStillStepsKey);
  return it != obs.low_dim.end() && !it->second.empty() && it->second[0] >= kick.still_steps;
}

Pose StallKickTarget(const Pose& X_WE, double distance_m, uint64_t episode_seed, int kick_index) {
  std::mt19937_64 rng(SplitMix64(episode_seed ^ (0x57A11C1CULL + static_cast<uint64_t>(kick_index))));
  std::normal_distribution<double> n01(0.0, 1.0);
  Pose X_WT = X_WE;
  X_WT.p += UpperHalfSphereDirection(rng, n01) * distance_m;
  return X_WT;
}

std::optional<Action> StallKickAction(const StallKick& kick, const Pose& X_WE, const Pose& X_WT) {
  if ((X_WE.p - X_WT.p).norm() < 0.01) return std::nullopt;
  return ActionToward(X_WE, X_WT, kick.gripper);
}

absl::StatusOr<Pose> EefPoseOfObservation(const Observation& obs) {
  auto p = obs.low_dim.find("robot0_eef_pos");
  auto q = obs.low_dim.find("robot0_eef_quat");
  if (p == obs.low_dim.end() || p->second.size() != 3) {
    return absl::InvalidArgumentError("observation has no robot0_eef_pos of 3 values");
  }
  if (q == obs.low_dim.end() || q->second.size() != 4) {
    return absl::InvalidArgumentError("observation has no robot0_eef_quat of 4 values");
  }
  Pose X;
  X.p = Eigen::Vector3d(p->second[0], p->second[1], p->second[2]);
  X.q = Eigen::Quaterniond(q->second[3], q->second[0], q->second[1], q->second[2]).normalized();
  return X;
}

}  // namespace flare::sim
