// Plain value types exchanged with the simulator core. No MuJoCo headers here.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/common/pose.h"
#include "core/common/seed.h"

namespace flare::sim {

// A 7-D OSC_POSE action in [-1, 1]: delta position (x 0.05 m), delta rotation vector (x 0.5 rad),
// gripper (-1 open, +1 close).
using Action = std::array<double, 7>;

inline constexpr double kActionPosScale_m = 0.05;
inline constexpr double kActionRotScale_rad = 0.5;
inline constexpr double kControlPeriod_s = 0.05;
inline constexpr int kPhysicsStepsPerControl = 25;

struct Image {
  int width_px = 0;
  int height_px = 0;
  std::vector<uint8_t> rgb;  // row-major, top row first, 3 bytes per pixel
};

struct Observation {
  double time_s = 0;
  int step = 0;
  // robomimic keys: robot0_eef_pos, robot0_eef_quat (x, y, z, w), robot0_gripper_qpos,
  // robot0_joint_pos, robot0_joint_vel, object (all object poses, pos + quat xyzw, concatenated),
  // and <object>_pos / <object>_quat per object.
  std::map<std::string, std::vector<double>> low_dim;
  std::map<std::string, Image> images;  // agentview_image, robot0_eye_in_hand_image when rendered
};

struct StepResult {
  double reward = 0;  // 1 when the task's success check holds
  bool success = false;
  bool done = false;  // success or horizon reached
  Pose target_pose_W;  // the OSC target this action commanded (MimicGen's target_pose)
};

enum class FaultKind { kDisplaceObject, kToppleObject, kDropObject, kPushArm };
const char* FaultKindName(FaultKind kind);

struct Fault {
  FaultKind kind = FaultKind::kDisplaceObject;
  std::string object;           // displace / topple: which object; drop: ignored
  double magnitude = 0.1;       // displace: metres; push: metres of end-effector offset
  uint64_t seed = 0;            // random direction
};

// `fault` as it is injected into the episode seeded with `episode_seed`: its seed mixed with the
// episode's (SplitMix64 of both), so each episode draws its own direction and the evaluation farm
// and `flare rollout` draw the same one for the same episode seed.
inline Fault FaultForEpisode(Fault fault, uint64_t episode_seed) {
  fault.seed = SplitMix64(fault.seed ^ episode_seed);
  return fault;
}

}  // namespace flare::sim
