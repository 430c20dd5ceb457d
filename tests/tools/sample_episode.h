// A synthetic, seeded EpisodeRecord with every field the dataset writer stores. Shared by
// dataset_test and flare_write_sample_dataset; no simulator needed.
#pragma once

#include <cstdint>
#include <random>
#include <string>

#include "core/data/episode.h"
#include "core/sim/types.h"

namespace flare::data::testing {

inline Pose RandomPose(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Pose X;
  X.p = Eigen::Vector3d(u(rng), u(rng), u(rng));
  X.q = Eigen::Quaterniond(u(rng), u(rng), u(rng), u(rng)).normalized();
  if (X.q.w() < 0) X.q.coeffs() *= -1.0;  // the reader returns w >= 0
  return X;
}

inline sim::Image RandomImage(std::mt19937& rng, int width_px, int height_px) {
  sim::Image image;
  image.width_px = width_px;
  image.height_px = height_px;
  image.rgb.resize(static_cast<size_t>(width_px) * height_px * 3);
  std::uniform_int_distribution<int> byte(0, 255);
  for (uint8_t& b : image.rgb) b = static_cast<uint8_t>(byte(rng));
  return image;
}

// num_steps >= 1. states[t][0] = t * kControlPeriod_s, matching how the reader rebuilds time_s.
inline EpisodeRecord MakeSampleEpisode(int num_steps, uint32_t seed, int image_width_px = 32,
                                       int image_height_px = 24) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const int N = num_steps;
  constexpr int kNq = 9, kNv = 9;
  EpisodeRecord r;
  r.model_xml = "<mujoco model=\"sample\"><worldbody><body name=\"mug\"/></worldbody></mujoco>";
  r.success = true;
  for (int t = 0; t < N; ++t) {
    sim::Action a;
    for (double& v : a) v = u(rng);
    r.actions.push_back(a);
    std::vector<double> state(1 + kNq + kNv);
    state[0] = t * sim::kControlPeriod_s;
    for (int j = 1; j < 1 + kNq + kNv; ++j) state[j] = u(rng);
    r.states.push_back(state);
    r.rewards.push_back(t == N - 1 ? 1.0 : 0.0);
    r.dones.push_back(t == N - 1 ? 1 : 0);
  }
  for (int t = 0; t <= N; ++t) {
    sim::Observation obs;
    obs.step = t;
    obs.time_s = t * sim::kControlPeriod_s;
    obs.low_dim["robot0_eef_pos"] = {u(rng), u(rng), u(rng)};
    obs.low_dim["robot0_eef_quat"] = {u(rng), u(rng), u(rng), u(rng)};
    obs.low_dim["robot0_gripper_qpos"] = {u(rng), u(rng)};
    std::vector<double> object(14);
    for (double& v : object) v = u(rng);
    obs.low_dim["object"] = object;
    obs.images["agentview_image"] = RandomImage(rng, image_width_px, image_height_px);
    obs.images["robot0_eye_in_hand_image"] = RandomImage(rng, image_width_px, image_height_px);
    r.observations.push_back(std::move(obs));
  }
  for (int t = 0; t < N; ++t) {
    r.eef_pose_W.push_back(RandomPose(rng));
    r.target_pose_W.push_back(RandomPose(rng));
    r.gripper_action.push_back(t < N / 2 ? -1.0 : 1.0);
    r.object_poses_W["mug"].push_back(RandomPose(rng));
    r.object_poses_W["coffee_machine"].push_back(RandomPose(rng));
    r.subtask_term_signals["grasp"].push_back(t >= N / 2 ? 1 : 0);
    // task, then a perturbation (not trained on), then bridging back.
    const int kind = t < N / 3 ? 0 : (t < 2 * N / 3 ? 1 : 2);
    r.segment_kind.push_back(kind);
    r.train_mask.push_back(kind == 1 ? 0 : 1);
  }
  r.src_demo_inds = {3, 1};
  r.src_demo_labels = {"demo_3", "demo_1"};
  return r;
}

}  // namespace flare::data::testing
