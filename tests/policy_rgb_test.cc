// rgb observation mode: a small CNN per camera + proprio. Training on a tiny dataset whose actions
// only the images explain drives the loss down and the trained policy reads the image; requests
// without a camera, or with one of another size, are INVALID_ARGUMENT naming it; the config and a
// dataset without images are refused with messages that say what is missing.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/data/episode.h"
#include "core/data/hdf5_writer.h"
#include "core/policy/features.h"
#include "core/policy/policy.h"
#include "core/policy/rgb_obs.h"
#include "core/policy/trainer.h"

namespace flare::policy {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

constexpr int kSize = 32;  // image side in pixels (the smallest sizes keep the test fast)

std::string SuiteDir() { return absl::StrCat(::testing::TempDir(), "/policy_rgb_", getpid()); }

// A dark image with a bright 6x6 square centred at (cx, cy) pixels.
sim::Image Square(int cx, int cy, int size = kSize) {
  sim::Image im;
  im.width_px = im.height_px = size;
  im.rgb.assign(static_cast<size_t>(size) * size * 3, 20);
  for (int y = cy - 3; y < cy + 3; ++y)
    for (int x = cx - 3; x < cx + 3; ++x)
      if (x >= 0 && y >= 0 && x < size && y < size)
        for (int ch = 0; ch < 3; ++ch) im.rgb[(y * size + x) * 3 + ch] = 235;
  return im;
}

sim::Observation Obs(int cx, int cy) {
  sim::Observation o;
  // The same proprio everywhere: only the agentview image tells demos apart.
  o.low_dim["robot0_eef_pos"] = {0.1, 0.0, 1.0};
  o.low_dim["robot0_eef_quat"] = {0, 0, 0, 1};
  o.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
  o.images["agentview_image"] = Square(cx, cy);
  o.images["robot0_eye_in_hand_image"] = Square(kSize / 2, kSize / 2);
  return o;
}

// The action that the square's position dictates: move toward it.
sim::Action Target(int cx, int cy) {
  sim::Action a{};
  a[0] = 0.8 * (cx - kSize / 2.0) / (kSize / 2.0);
  a[1] = 0.8 * (cy - kSize / 2.0) / (kSize / 2.0);
  a[6] = 1;
  return a;
}

std::string WriteRgbDataset(const std::string& name, int demos, bool images) {
  fs::create_directories(SuiteDir());
  const std::string path = SuiteDir() + "/" + name + ".hdf5";
  data::DatasetWriterOptions wo;
  wo.env_name = "Synthetic";
  wo.overwrite = true;
  wo.store_images = images;
  auto w = data::DatasetWriter::Create(path, wo);
  EXPECT_TRUE(w.ok()) << w.status();
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> pos(5, kSize - 6);
  for (int d = 0; d < demos; ++d) {
    const int cx = pos(rng), cy = pos(rng);
    data::EpisodeRecord r;
    r.model_xml = "<mujoco/>";
    const int N = 8;
    for (int t = 0; t <= N; ++t) {
      sim::Observation o = Obs(cx, cy);
      o.step = t;
      r.observations.push_back(o);
    }
    for (int t = 0; t < N; ++t) {
      r.actions.push_back(Target(cx, cy));
      r.states.push_back({t * 0.05, 0.0});
      r.rewards.push_back(0);
      r.dones.push_back(t == N - 1);
    }
    r.success = true;
    EXPECT_TRUE((*w)->AppendDemo(r).ok());
  }
  EXPECT_TRUE((*w)->Finalize().ok());
  return path;
}

TrainOptions RgbOptions(const std::string& data, const std::string& out, int steps) {
  TrainOptions o;
  o.data_paths = {data};
  o.out_dir = out;
  o.instruction = "reach the square";
  o.steps = steps;
  o.batch_size = 32;
  o.lr = 3e-3;
  o.eval_every = 100;
  o.checkpoint_every = 1000;
  o.resume = false;
  o.model.obs_mode = "rgb";
  o.model.image_size = kSize;
  o.model.hidden = 64;
  o.model.lang_dim = 16;
  o.model.lang_heads = 2;
  o.model.vocab_size = 64;
  o.model.max_tokens = 8;
  o.model.chunk = 2;
  return o;
}

class RgbPolicy : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    model_ = new std::string(SuiteDir() + "/model");
    fs::remove_all(*model_);
    auto r = Train(RgbOptions(WriteRgbDataset("squares", 40, true), *model_, 400));
    ASSERT_TRUE(r.ok()) << r.status();
    report_ = new TrainReport(*r);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(SuiteDir(), ec);
  }
  static InferRequest Request(int cx, int cy) {
    InferRequest r;
    r.adapter_id = kBaseAdapterId;
    const sim::Observation o = Obs(cx, cy);
    r.low_dim = o.low_dim;
    r.images = o.images;
    r.instruction = "reach the square";
    return r;
  }
  static std::string* model_;
  static TrainReport* report_;
};
std::string* RgbPolicy::model_;
TrainReport* RgbPolicy::report_;

TEST_F(RgbPolicy, TrainingDrivesTheLossDownAndThePolicyReadsTheImage) {
  EXPECT_LT(report_->final_loss, 0.5 * report_->first_loss) << report_->first_loss << " -> " << report_->final_loss;
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->config().obs_mode, "rgb");
  EXPECT_THAT((*policy)->config().cameras, ::testing::ElementsAre("agentview_image", "robot0_eye_in_hand_image"));
  EXPECT_EQ((*policy)->config().max_objects, 0);
  EXPECT_THAT((*policy)->RequiredLowDimKeys(), ::testing::Not(::testing::Contains("object")));
  // Same proprio, the square left or right: the x action follows the image.
  auto left = (*policy)->Infer(Request(7, kSize / 2));
  auto right = (*policy)->Infer(Request(kSize - 8, kSize / 2));
  ASSERT_TRUE(left.ok()) << left.status();
  ASSERT_TRUE(right.ok()) << right.status();
  ASSERT_EQ(left->chunk.size(), 2u);
  std::printf("loss %.4f -> %.4f (valid %.4f), x action with the square left %.3f, right %.3f (targets %.3f, %.3f)\n",
              report_->first_loss, report_->final_loss, report_->valid_loss, left->chunk[0][0], right->chunk[0][0],
              Target(7, 0)[0], Target(kSize - 8, 0)[0]);
  EXPECT_LT(left->chunk[0][0], right->chunk[0][0] - 0.3) << left->chunk[0][0] << " vs " << right->chunk[0][0];
}

TEST_F(RgbPolicy, MissingCameraIsInvalidArgumentNamingIt) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request(10, 10);
  r.images.erase("robot0_eye_in_hand_image");
  auto res = (*policy)->Infer(r);
  ASSERT_EQ(res.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(res.status().message(), HasSubstr("lacks camera image 'robot0_eye_in_hand_image'"));
}

TEST_F(RgbPolicy, WrongImageSizeIsInvalidArgument) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request(10, 10);
  r.images["agentview_image"] = Square(8, 8, 84);
  InferRequest truncated = Request(10, 10);
  truncated.images["agentview_image"].rgb.resize(100);
  auto results = (*policy)->InferBatch({r, truncated, Request(12, 12)});
  ASSERT_EQ(results[0].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(results[0].status().message(), HasSubstr("'agentview_image' is 84x84; the model takes 32x32"));
  ASSERT_EQ(results[1].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(results[1].status().message(), HasSubstr("has 100 bytes, expected 3072"));
  EXPECT_TRUE(results[2].ok()) << results[2].status();  // the valid row still runs
  EXPECT_EQ(results[2]->batch_size, 1);
}

TEST_F(RgbPolicy, MissingProprioKeyIsInvalidArgumentAndObjectIsNotNeeded) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request(10, 10);
  EXPECT_EQ(r.low_dim.count("object"), 0u);
  EXPECT_TRUE((*policy)->Infer(r).ok());
  r.low_dim.erase("robot0_gripper_qpos");
  auto res = (*policy)->Infer(r);
  ASSERT_EQ(res.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(res.status().message(), HasSubstr("'robot0_gripper_qpos'"));
}

TEST_F(RgbPolicy, AdapterTrainsOnTheFrozenRgbBackboneAndLoads) {
  TrainOptions a = RgbOptions(WriteRgbDataset("squares_adapter", 10, true), *model_ + "/adapters/sq", 30);
  a.backbone_dir = *model_;
  a.adapter_name = "sq";
  a.rank = 2;
  a.alpha = 4;
  auto r = Train(a);
  ASSERT_TRUE(r.ok()) << r.status();
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest req = Request(10, 10);
  req.adapter_id = "sq";
  EXPECT_TRUE((*policy)->Infer(req).ok());
  fs::remove_all(*model_ + "/adapters");
}

TEST(RgbConfig, DatasetWithoutImagesIsInvalidArgument) {
  const std::string out = SuiteDir() + "/noimg_model";
  auto r = Train(RgbOptions(WriteRgbDataset("noimages", 4, false), out, 5));
  ASSERT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(r.status().message(), HasSubstr("lacks camera image 'agentview_image'"));
  EXPECT_THAT(r.status().message(), HasSubstr("flare demos --images"));
  std::error_code ec;
  fs::remove_all(SuiteDir(), ec);
}

TEST(RgbConfig, ConfigFieldsAreCheckedAndRoundTrip) {
  ModelConfig c;
  c.obs_mode = "rgb";
  c.image_size = 48;
  ASSERT_TRUE(PrepareRgbConfig(&c).ok());
  EXPECT_EQ(c.max_objects, 0);
  EXPECT_EQ(c.FeatureDim(), 15);
  c.norm.obs_mean.assign(15, 0);
  c.norm.obs_std.assign(15, 1);
  c.norm.act_mean.assign(7, 0);
  c.norm.act_std.assign(7, 1);
  auto back = ParseModelConfig(ModelConfigToJson(c), "cfg");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->cameras, DefaultRgbCameras());
  EXPECT_EQ(back->image_size, 48);

  std::string text = ModelConfigToJson(c);
  auto no_cams = ParseModelConfig(std::string(text).replace(text.find("\"cameras\""), 9, "\"cams\""), "cfg");
  ASSERT_EQ(no_cams.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(no_cams.status().message(), HasSubstr("needs cameras"));

  ModelConfig low;
  low.norm = c.norm;
  low.norm.obs_mean.assign(low.FeatureDim(), 0);
  low.norm.obs_std.assign(low.FeatureDim(), 1);
  std::string low_text = ModelConfigToJson(low);
  low_text.insert(low_text.rfind('}'), ", \"cameras\": [\"agentview_image\"]");
  auto stray = ParseModelConfig(low_text, "cfg");
  ASSERT_EQ(stray.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(stray.status().message(), HasSubstr("only for obs_mode \"rgb\""));

  ModelConfig tiny;
  tiny.obs_mode = "rgb";
  tiny.image_size = 16;
  EXPECT_EQ(PrepareRgbConfig(&tiny).code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::policy
