// Shared by the policy tests: a synthetic low_dim dataset with a training mask, small training
// options that train in seconds, and inference requests.
#pragma once

#include <algorithm>
#include <filesystem>
#include <random>
#include <string>
#include <unistd.h>

#include <gtest/gtest.h>

#include "core/data/episode.h"
#include "core/data/hdf5_writer.h"
#include "core/policy/policy.h"
#include "core/policy/safetensors.h"
#include "core/policy/trainer.h"

namespace flare::policy::testing {

namespace fs = std::filesystem;

// ctest runs every test of a suite in its own process, in parallel: each process keeps its files
// apart, or one suite's set-up would overwrite another's model mid-read.
inline std::string FixtureDir() { return ::testing::TempDir() + "/policy_runtime_" + std::to_string(getpid()); }

// The expert of the synthetic task: move toward the first object, gripper by height.
inline sim::Action SyntheticAction(const sim::Observation& o, double bias) {
  const auto& p = o.low_dim.at("robot0_eef_pos");
  const auto& obj = o.low_dim.at("object");
  sim::Action a{};
  for (int k = 0; k < 3; ++k) a[k] = std::clamp(2.0 * (obj[k] - p[k]) + bias, -1.0, 1.0);
  a[6] = p[2] > 0 ? 1.0 : -1.0;
  return a;
}

// `demos` episodes of 30 steps that reach toward an object; steps with t % 3 == 1 are masked out and carry `masked_value` in every
// action dimension (a perturbation the policy must never learn).
inline std::string WriteDataset(const std::string& name, int demos, double bias, double masked_value = 0.0) {
  const std::string dir = FixtureDir();
  fs::create_directories(dir);
  const std::string path = dir + "/" + name + ".hdf5";
  data::DatasetWriterOptions wo;
  wo.env_name = "Synthetic";
  wo.task_id = "";
  wo.overwrite = true;
  wo.store_images = false;
  auto w = data::DatasetWriter::Create(path, wo);
  EXPECT_TRUE(w.ok()) << w.status();
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(-0.3, 0.3);
  for (int d = 0; d < demos; ++d) {
    data::EpisodeRecord r;
    r.model_xml = "<mujoco/>";
    const int N = 30;
    // The end effector closes a tenth of its distance to the object each step, so the whole chunk of
    // future actions is a function of the current observation.
    std::vector<double> p = {u(rng), u(rng), u(rng)};
    const std::vector<double> obj = {u(rng), u(rng), u(rng), 0, 0, 0, 1};
    for (int t = 0; t <= N; ++t) {
      sim::Observation o;
      o.step = t;
      o.low_dim["robot0_eef_pos"] = p;
      o.low_dim["robot0_eef_quat"] = {0, 0, 0, 1};
      o.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
      o.low_dim["object"] = obj;
      r.observations.push_back(o);
      for (int k = 0; k < 3; ++k) p[k] += 0.1 * (obj[k] - p[k]);
    }
    for (int t = 0; t < N; ++t) {
      const bool masked = t % 3 == 1;
      sim::Action a = SyntheticAction(r.observations[t], bias);
      if (masked) a.fill(masked_value);
      r.actions.push_back(a);
      r.states.push_back({t * 0.05, 0.0});
      r.rewards.push_back(0);
      r.dones.push_back(t == N - 1);
      r.segment_kind.push_back(masked ? 1 : 0);
      r.train_mask.push_back(masked ? 0 : 1);
    }
    r.success = true;
    EXPECT_TRUE((*w)->AppendDemo(r).ok());
  }
  EXPECT_TRUE((*w)->Finalize().ok());
  return path;
}

inline TrainOptions SmallOptions(const std::string& data, const std::string& out, int steps) {
  TrainOptions o;
  o.data_paths = {data};
  o.out_dir = out;
  o.instruction = "reach the cube";
  o.steps = steps;
  o.batch_size = 64;
  o.lr = 3e-3;  // the tiny problem trains faster than the paper's rate; the CLI default stays 2.5e-4
  o.eval_every = 100;
  o.checkpoint_every = 100;
  o.model.hidden = 64;
  o.model.lang_dim = 16;
  o.model.lang_heads = 2;
  o.model.vocab_size = 64;
  o.model.max_tokens = 8;
  o.model.chunk = 3;
  o.model.max_objects = 2;
  o.resume = false;
  return o;
}

inline std::string Fresh(const std::string& name) {
  const std::string d = FixtureDir() + "/" + name;
  fs::remove_all(d);
  return d;
}

inline std::string ReadBytes(const std::string& path) { return *ReadFileToString(path); }

inline InferRequest Request(const std::string& adapter, double x) {
  InferRequest r;
  r.adapter_id = adapter;
  r.low_dim["robot0_eef_pos"] = {x, 0.1, -0.1};
  r.low_dim["robot0_eef_quat"] = {0, 0, 0, 1};
  r.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
  r.low_dim["object"] = {0.2, -0.1, 0.1, 0, 0, 0, 1};
  r.instruction = "reach the cube";
  return r;
}

}  // namespace flare::policy::testing
