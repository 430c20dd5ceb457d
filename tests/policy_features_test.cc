// The policy's input side without libtorch: low_dim features, headings, the tokeniser and the
// model config parser.
#include "core/policy/features.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

namespace flare::policy {
namespace {

using ::testing::HasSubstr;

std::map<std::string, std::vector<double>> Obs() {
  return {{"robot0_eef_pos", {0.1, 0.2, 1.0}},
          {"robot0_eef_quat", {1, 0, 0, 0}},
          {"robot0_gripper_qpos", {0.02, -0.02}},
          {"object", {0.3, 0.2, 0.8, 0, 0, std::sin(0.25), std::cos(0.25)}}};
}

TEST(FeaturesTest, LayoutHoldsRelativePositionsAndRelativeHeadings) {
  auto f = LowDimFeatures(Obs(), 2);
  ASSERT_TRUE(f.ok()) << f.status();
  ModelConfig c;
  c.max_objects = 2;
  ASSERT_EQ(static_cast<int>(f->size()), c.FeatureDim());
  // Object slot 0 starts after 9 proprio values and 6 gripper heading values.
  const float* slot = f->data() + 15;
  EXPECT_FLOAT_EQ(slot[7], 0.2f);   // x relative to the gripper
  EXPECT_FLOAT_EQ(slot[9], -0.2f);  // z relative
  // Object yaw 0.5 rad, gripper yaw 0 (pointing down, x axis along world x).
  EXPECT_NEAR(slot[10], std::sin(0.5), 1e-6);
  EXPECT_NEAR(slot[11], std::cos(0.5), 1e-6);
  EXPECT_NEAR(slot[14], std::sin(2.0), 1e-6);
  for (int i = 15 + 16; i < c.FeatureDim(); ++i) EXPECT_EQ((*f)[i], 0.0f) << "unused slot " << i;
}

TEST(FeaturesTest, HeadingOfQuaternion) {
  const double yaw = 1.2;
  const double q[4] = {0, 0, std::sin(yaw / 2), std::cos(yaw / 2)};
  EXPECT_NEAR(HeadingOfQuatXyzw(q), yaw, 1e-12);
  const double neg[4] = {0, 0, -std::sin(yaw / 2), -std::cos(yaw / 2)};  // the same rotation
  EXPECT_NEAR(HeadingOfQuatXyzw(neg), yaw, 1e-12);
}

TEST(FeaturesTest, RejectsMissingWrongAndNonFiniteKeys) {
  auto o = Obs();
  o.erase("robot0_gripper_qpos");
  EXPECT_THAT(std::string(LowDimFeatures(o, 2).status().message()), HasSubstr("lacks low_dim key 'robot0_gripper_qpos'"));
  o = Obs();
  o["object"].push_back(1.0);
  EXPECT_THAT(std::string(LowDimFeatures(o, 2).status().message()), HasSubstr("not a multiple of 7"));
  o = Obs();
  o["robot0_eef_pos"][0] = INFINITY;
  EXPECT_EQ(LowDimFeatures(o, 2).status().code(), absl::StatusCode::kInvalidArgument);
  o = Obs();
  o["object"].insert(o["object"].end(), 14, 0.0);
  EXPECT_THAT(std::string(LowDimFeatures(o, 2).status().message()), HasSubstr("holds 3 objects; the model has 2 slots"));
}

TEST(FeaturesTest, TokeniserIsCaseAndPunctuationInsensitiveAndPads) {
  const auto a = Tokenize("Stack the red cube.", 100, 8);
  const auto b = Tokenize("stack THE red, cube", 100, 8);
  EXPECT_EQ(a, b);
  ASSERT_EQ(a.size(), 8u);
  EXPECT_EQ(a[0], 1);
  EXPECT_EQ(a[5], 0);
  for (int i = 1; i < 5; ++i) EXPECT_GE(a[i], 2);
  EXPECT_NE(Tokenize("open the lid", 100, 8), a);
  EXPECT_EQ(Tokenize("a b c d e f g h i j", 100, 4).size(), 4u);
}

TEST(FeaturesTest, ModelConfigRoundTripsAndRejectsBadNormalisation) {
  ModelConfig c;
  c.max_objects = 1;
  c.norm.obs_mean.assign(c.FeatureDim(), 0.5f);
  c.norm.obs_std.assign(c.FeatureDim(), 2.0f);
  c.norm.act_mean.assign(7, 0.0f);
  c.norm.act_std.assign(7, 1.0f);
  auto back = ParseModelConfig(ModelConfigToJson(c), "cfg");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->FeatureDim(), c.FeatureDim());
  EXPECT_EQ(back->norm.obs_std, c.norm.obs_std);
  c.norm.act_std[3] = 0.0f;
  auto bad = ParseModelConfig(ModelConfigToJson(c), "cfg");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("normalization.act_std holds 0"));
  EXPECT_THAT(std::string(ParseModelConfig("{\"obs_mode\": \"rgb\"}", "cfg").status().message()), HasSubstr("obs_mode"));
}

}  // namespace
}  // namespace flare::policy
