// The policy's input side without libtorch: low_dim features, headings, the tokeniser and the
// model config parser.
#include "core/policy/features.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/still.h"

namespace flare::policy {
namespace {

using ::testing::HasSubstr;

std::map<std::string, std::vector<double>> Obs() {
  return {{"robot0_eef_pos", {0.1, 0.2, 1.0}},
          {"robot0_eef_quat", {1, 0, 0, 0}},
          {"robot0_gripper_qpos", {0.02, -0.02}},
          {"object", {0.3, 0.2, 0.8, 0, 0, std::sin(0.25), std::cos(0.25)}}};
}

// Parses a model config's text with its first `from` replaced by `to` (a failure when `from` is
// not in it).
absl::Status ParseWithReplaced(std::string text, const std::string& from, const std::string& to) {
  const size_t at = text.find(from);
  if (at == std::string::npos) {
    ADD_FAILURE() << "no " << from << " in the config";
    return absl::OkStatus();
  }
  return ParseModelConfig(text.replace(at, from.size(), to), "cfg").status();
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

TEST(FeaturesTest, NearFieldAppendsSaturatedRelativePositionsPerSlot) {
  auto f = LowDimFeatures(Obs(), 2, 0.02);
  ASSERT_TRUE(f.ok()) << f.status();
  ModelConfig c;
  c.max_objects = 2;
  c.near_field_m = 0.02;
  ASSERT_EQ(static_cast<int>(f->size()), c.FeatureDim());
  EXPECT_EQ(c.FeatureDim(), 15 + 19 * 2);
  const float* slot = f->data() + 15;
  // The object is 0.2 m ahead in x (saturated), level in y (0) and 0.2 m below in z.
  EXPECT_NEAR(slot[16], std::tanh(0.2 / 0.02), 1e-6);
  EXPECT_NEAR(slot[17], 0.0, 1e-6);
  EXPECT_NEAR(slot[18], std::tanh(-0.2 / 0.02), 1e-6);
  auto o = Obs();
  o["object"][1] = 0.205;  // 5 mm off in y: resolved, not saturated
  f = LowDimFeatures(o, 2, 0.02);
  ASSERT_TRUE(f.ok());
  EXPECT_NEAR((*f)[15 + 17], std::tanh(0.005 / 0.02), 1e-6);
  for (int i = 15 + 19; i < c.FeatureDim(); ++i) EXPECT_EQ((*f)[i], 0.0f) << "unused slot " << i;
}

TEST(FeaturesTest, ObjectAxesGiveTiltTheSameForAFlippedAxis) {
  ModelConfig c;
  c.max_objects = 2;
  c.object_axes = true;
  auto o = Obs();
  // The object lies on its side: turned 90 degrees about world x, so its z axis points along -y.
  const double h = std::sqrt(0.5);
  for (int k = 0; k < 4; ++k) o["object"][3 + k] = std::vector<double>{h, 0, 0, h}[k];
  auto f = LowDimFeatures(o, 2, 0, true);
  ASSERT_TRUE(f.ok()) << f.status();
  ASSERT_EQ(static_cast<int>(f->size()), c.FeatureDim());
  EXPECT_EQ(c.FeatureDim(), 15 + 16 * 2 + 6 + 6 * 2);
  // The gripper's quaternion (1, 0, 0, 0) is a half turn about x: x axis along +x, z axis down.
  const float* g = f->data() + 15 + 16 * 2;
  EXPECT_NEAR(g[0], 1, 1e-6);
  EXPECT_NEAR(g[5], -1, 1e-6);
  const float* a = g + 6;  // xx, yy, zz, xy, xz, yz of the object's axis (0, -1, 0)
  EXPECT_NEAR(a[1], 1, 1e-6);
  EXPECT_NEAR(a[2], 0, 1e-6);
  EXPECT_NEAR(a[5], 0, 1e-6);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(a[6 + i], 0.0f) << "unused slot " << i;
  // Turned the other way (z axis along +y): the same features, as for a pod alike end to end.
  o["object"][3] = -h;
  auto flipped = LowDimFeatures(o, 2, 0, true);
  ASSERT_TRUE(flipped.ok());
  for (int i = 0; i < 6; ++i) EXPECT_NEAR((*flipped)[a - f->data() + i], a[i], 1e-6) << i;
  // Without the option the vector is as before.
  EXPECT_EQ(static_cast<int>(LowDimFeatures(o, 2).value().size()), 15 + 16 * 2);
}

TEST(FeaturesTest, ObjectAxesRoundTripAndMustBeABoolean) {
  ModelConfig c;
  c.max_objects = 1;
  c.object_axes = true;
  c.norm.obs_mean.assign(c.FeatureDim(), 0.0f);
  c.norm.obs_std.assign(c.FeatureDim(), 1.0f);
  c.norm.act_mean.assign(7, 0.0f);
  c.norm.act_std.assign(7, 1.0f);
  std::string text = ModelConfigToJson(c);
  auto back = ParseModelConfig(text, "cfg");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(back->object_axes);
  EXPECT_EQ(back->FeatureDim(), 15 + 16 + 6 + 6);
  const absl::Status r = ParseWithReplaced(text, "\"object_axes\": true", "\"object_axes\": 1");
  EXPECT_EQ(r.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.message()), HasSubstr("object_axes must be true or false"));
}

ModelConfig ConfigWithNorm(const std::string& head, double near_field_m) {
  ModelConfig c;
  c.max_objects = 1;
  c.head = head;
  c.near_field_m = near_field_m;
  c.flow_steps = 7;
  c.norm.obs_mean.assign(c.FeatureDim(), 0.5f);
  c.norm.obs_std.assign(c.FeatureDim(), 2.0f);
  c.norm.act_mean.assign(7, 0.0f);
  c.norm.act_std.assign(7, 1.0f);
  return c;
}

TEST(FeaturesTest, FlowHeadAndNearFieldRoundTrip) {
  auto back = ParseModelConfig(ModelConfigToJson(ConfigWithNorm("flow", 0.015)), "cfg");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->head, "flow");
  EXPECT_EQ(back->flow_steps, 7);
  EXPECT_DOUBLE_EQ(back->near_field_m, 0.015);
  EXPECT_EQ(back->FlowInputDim(), back->chunk * 7 + ModelConfig::kFlowTimeFeatures);
  // A config written before either existed reads as regression without the near field.
  auto old = ParseModelConfig(ModelConfigToJson(ConfigWithNorm("regression", 0)), "cfg");
  ASSERT_TRUE(old.ok()) << old.status();
  EXPECT_EQ(old->near_field_m, 0);
  EXPECT_EQ(old->FlowInputDim(), 0);
}

TEST(FeaturesTest, RejectsUnknownHeadBadFlowStepsAndBadNearField) {
  std::string text = ModelConfigToJson(ConfigWithNorm("flow", 0.02));
  auto with = [&](const std::string& from, const std::string& to) {
    std::string t = text;
    const size_t at = t.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    return t.replace(at, from.size(), to);
  };
  auto r = ParseModelConfig(with("\"head\": \"flow\"", "\"head\": \"diffusion\""), "cfg");
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("head must be \"regression\" or \"flow\""));
  r = ParseModelConfig(with("\"flow_steps\": 7", "\"flow_steps\": 0"), "cfg");
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("flow_steps must be an integer in [1, 1000]"));
  r = ParseModelConfig(with("\"near_field_m\": 0.02", "\"near_field_m\": -1"), "cfg");
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("near_field_m must be a number in [0, 1]"));
}

TEST(FeaturesTest, StillStepsAppendTheCappedCountLast) {
  auto o = Obs();
  o["robot0_eef_still_steps"] = {4};
  auto f = LowDimFeatures(o, 2, 0, false, 10);
  ASSERT_TRUE(f.ok()) << f.status();
  ASSERT_EQ(static_cast<int>(f->size()), ModelConfig::LowDimFeatureDim(2, 0, false, 10));
  EXPECT_EQ(static_cast<int>(f->size()), 15 + 16 * 2 + 1);
  EXPECT_FLOAT_EQ(f->back(), 0.4f);
  o["robot0_eef_still_steps"] = {25};
  EXPECT_FLOAT_EQ(LowDimFeatures(o, 2, 0, false, 10)->back(), 1.0f) << "capped";
  // Without the option the key is ignored; with it, it must be there and be a count.
  EXPECT_EQ(static_cast<int>(LowDimFeatures(o, 2).value().size()), 15 + 16 * 2);
  o["robot0_eef_still_steps"] = {-1};
  auto r = LowDimFeatures(o, 2, 0, false, 10);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("'robot0_eef_still_steps' is negative"));
  o.erase("robot0_eef_still_steps");
  r = LowDimFeatures(o, 2, 0, false, 10);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("lacks low_dim key 'robot0_eef_still_steps'"));
}

TEST(FeaturesTest, StillStepsOfATrajectoryRestartWhenTheHandMoves) {
  // Steps of 0.5 mm, 0.5 mm, 2 mm, 0 and 0.9 mm.
  const std::vector<std::array<double, 3>> p = {
      {0, 0, 1}, {0.0005, 0, 1}, {0.001, 0, 1}, {0.003, 0, 1}, {0.003, 0, 1}, {0.003, 0.0009, 1}};
  EXPECT_EQ(StillStepsOfTrajectory(p), (std::vector<int>{0, 1, 2, 0, 1, 2}));
  EXPECT_TRUE(StillStepsOfTrajectory({}).empty());
}

TEST(FeaturesTest, StillStepsCapRoundTripsAndIsRangeChecked) {
  ModelConfig c = ConfigWithNorm("regression", 0);
  c.still_cap_steps = 10;
  c.norm.obs_mean.assign(c.FeatureDim(), 0.0f);
  c.norm.obs_std.assign(c.FeatureDim(), 1.0f);
  std::string text = ModelConfigToJson(c);
  auto back = ParseModelConfig(text, "cfg");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->still_cap_steps, 10);
  EXPECT_EQ(back->FeatureDim(), 15 + 16 + 1);
  const absl::Status r = ParseWithReplaced(text, "\"still_cap_steps\": 10", "\"still_cap_steps\": -2");
  EXPECT_EQ(r.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.message()), HasSubstr("still_cap_steps must be an integer in [0, 1000]"));
  // Configs written before the option read as without it.
  EXPECT_EQ(ParseModelConfig(ModelConfigToJson(ConfigWithNorm("regression", 0)), "cfg")->still_cap_steps, 0);
}

TEST(FeaturesTest, StillStepsFromRecordedPositionsMatchTheSimulators) {
  // The trainer derives the count from recorded hand positions; the simulator reports it. On an
  // expert episode (which pauses before every grasp and release) the two must agree step by step.
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), "stack_d0");
  ASSERT_TRUE(spec.ok()) << spec.status();
  auto env = sim::Env::Create(*spec);
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(11).ok());
  auto expert = sim::ScriptedExpert::Create(*spec, 11);
  ASSERT_TRUE(expert.ok()) << expert.status();
  std::vector<std::array<double, 3>> eef_pos_m;
  std::vector<int> reported;
  auto ep = sim::RunExpertEpisode(**env, **expert, [&](const sim::Observation& obs, const sim::Action&, const sim::StepResult&) {
    const auto& p = obs.low_dim.at("robot0_eef_pos");
    eef_pos_m.push_back({p[0], p[1], p[2]});
    reported.push_back(static_cast<int>(obs.low_dim.at(sim::kStillStepsKey).at(0)));
  });
  ASSERT_TRUE(ep.ok()) << ep.status();
  ASSERT_GT(reported.size(), 50u);
  EXPECT_EQ(StillStepsOfTrajectory(eef_pos_m), reported);
  EXPECT_GE(*std::max_element(reported.begin(), reported.end()), 3) << "the expert's pauses show in the count";
}

}  // namespace
}  // namespace flare::policy
