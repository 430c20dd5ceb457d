// One recorded episode in memory, shaped like a robomimic/MimicGen demo group.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "core/common/pose.h"
#include "core/sim/types.h"

namespace flare::data {

// FLARE's per-step segment labels.
enum class SegmentKind : int { kTask = 0, kPerturbation = 1, kBridging = 2 };

struct EpisodeRecord {
  std::string model_xml;  // the MJCF the episode ran on (robomimic's model_file attribute)
  // Per control step t in [0, N): the observation before the action, the action, the state before it.
  std::vector<sim::Action> actions;
  std::vector<std::vector<double>> states;  // [time, qpos, qvel]
  std::vector<double> rewards;
  std::vector<int> dones;
  // N + 1 observations: obs[t] precedes action t, obs[N] follows the last action (next_obs[t] = obs[t+1]).
  std::vector<sim::Observation> observations;

  // MimicGen's datagen_info, per step.
  std::vector<Pose> eef_pose_W;
  std::vector<Pose> target_pose_W;
  std::vector<double> gripper_action;
  std::map<std::string, std::vector<Pose>> object_poses_W;
  std::map<std::string, std::vector<int>> subtask_term_signals;

  // FLARE's labels: segment kind per step and the training mask (1 = a training target).
  std::vector<int> segment_kind;
  std::vector<int> train_mask;

  // Provenance of generated demos: which source demos each subtask segment came from.
  std::vector<int> src_demo_inds;
  std::vector<std::string> src_demo_labels;

  bool success = false;
};

}  // namespace flare::data
