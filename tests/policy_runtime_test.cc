// The policy runtime without gRPC: training on a tiny dataset fits it (and respects the training
// mask, resumes exactly, is deterministic), adapters train on a frozen backbone and load into the
// registry, every bad input gets its status with the registry unchanged, and concurrent sessions on
// different adapters stay isolated through the batcher.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <thread>

#include "core/data/episode.h"
#include "core/data/hdf5_writer.h"
#include "core/policy/adapter.h"
#include "core/policy/batcher.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/policy/safetensors.h"
#include "core/policy/trainer.h"
#include "nlohmann/json.hpp"
#include "tests/tools/policy_fixture.h"

namespace flare::policy {
namespace {

using namespace flare::policy::testing;

namespace fs = std::filesystem;
using ::testing::HasSubstr;

// The largest error of the first action's x, y, z against the synthetic expert, over three probe
// observations; each probe's chunk also goes to `check` (e.g. for more assertions).
double FirstActionError(Policy& policy,
                        const std::function<void(const InferRequest&, const InferResult&)>& check = nullptr) {
  double err = 0;
  for (double x : {-0.2, 0.0, 0.2}) {
    InferRequest r = Request(kBaseAdapterId, x);
    auto res = policy.Infer(r);
    EXPECT_TRUE(res.ok()) << res.status();
    if (!res.ok()) return INFINITY;
    if (check) check(r, *res);
    sim::Observation o;
    o.low_dim = r.low_dim;
    const sim::Action want = SyntheticAction(o, 0.0);
    for (int k = 0; k < 3; ++k) err = std::max(err, std::fabs(res->chunk[0][k] - want[k]));
  }
  return err;
}

// One trained backbone and two adapters shared by the tests below (trained once).
class TrainedModel : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    data_ = new std::string(WriteDataset("base", 20, 0.0, 0.9));
    shifted_ = new std::string(WriteDataset("shifted", 20, 0.5));
    model_ = new std::string(Fresh("model"));
    auto r = Train(SmallOptions(*data_, *model_, 600));
    ASSERT_TRUE(r.ok()) << r.status();
    report_ = new TrainReport(*r);
    TrainOptions a = SmallOptions(*shifted_, *model_ + "/adapters/shifted", 400);
    a.backbone_dir = *model_;
    a.adapter_name = "shifted";
    a.rank = 4;
    a.alpha = 8;
    auto ra = Train(a);
    ASSERT_TRUE(ra.ok()) << ra.status();
    adapter_report_ = new TrainReport(*ra);
    a.out_dir = *model_ + "/adapters/shifted_r2";
    a.rank = 2;
    a.alpha = 4;
    a.steps = 100;
    ASSERT_TRUE(Train(a).ok());
  }
  static std::string *data_, *shifted_, *model_;
  static TrainReport *report_, *adapter_report_;
};
std::string *TrainedModel::data_, *TrainedModel::shifted_, *TrainedModel::model_;
TrainReport *TrainedModel::report_, *TrainedModel::adapter_report_;

TEST_F(TrainedModel, TrainingDrivesTheLossDownAndFitsTheData) {
  EXPECT_LT(report_->final_loss, 0.35 * report_->first_loss) << report_->first_loss << " -> " << report_->final_loss;
  EXPECT_LT(report_->valid_loss, 0.35 * report_->first_loss);
  // 18 training demos (every tenth is held out) of 30 steps, a third of them masked.
  EXPECT_EQ(report_->train_demos, 18);
  EXPECT_EQ(report_->valid_demos, 2);
  EXPECT_EQ(report_->train_samples, 18 * 20);
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  const double err = FirstActionError(**policy, [](const InferRequest&, const InferResult& res) {
    EXPECT_EQ(res.chunk.size(), 3u);
  });
  // Masked steps carry 0.9: had they been targets, the first action would be pulled toward it.
  EXPECT_LT(err, 0.15);
}

TEST_F(TrainedModel, SameSeedGivesTheSameModelAndResumeContinuesExactly) {
  const std::string a = Fresh("det_a"), b = Fresh("det_b");
  TrainOptions o = SmallOptions(*data_, a, 200);
  auto whole = Train(o);
  ASSERT_TRUE(whole.ok());
  o.out_dir = b;
  o.steps = 100;  // stop half-way (a checkpoint at 100) ...
  ASSERT_TRUE(Train(o).ok());
  o.steps = 200;  // ... and resume to 200
  o.resume = true;
  auto r = Train(o);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->resumed_from, 100);
  EXPECT_EQ(ReadBytes(a + "/model.safetensors"), ReadBytes(b + "/model.safetensors"));
  // The resumed run reports the whole run's losses, not those of its second half.
  EXPECT_DOUBLE_EQ(r->first_loss, whole->first_loss);
  EXPECT_DOUBLE_EQ(r->final_loss, whole->final_loss);
}

// A resume with no steps left keeps the finished run's figures in training_log.json.
TEST_F(TrainedModel, AResumeWithNoStepsLeftKeepsTheRunsLossFigures) {
  const std::string dir = Fresh("no_steps_left");
  TrainOptions o = SmallOptions(*data_, dir, 120);
  auto first = Train(o);
  ASSERT_TRUE(first.ok()) << first.status();
  o.resume = true;
  auto again = Train(o);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->resumed_from, 120);
  EXPECT_GT(first->first_loss, 0);
  EXPECT_DOUBLE_EQ(again->first_loss, first->first_loss);
  EXPECT_DOUBLE_EQ(again->final_loss, first->final_loss);
  const auto log = nlohmann::json::parse(ReadBytes(dir + "/training_log.json"));
  EXPECT_DOUBLE_EQ(log.at("first_loss").get<double>(), first->first_loss);
  EXPECT_DOUBLE_EQ(log.at("final_loss").get<double>(), first->final_loss);
}

// A progress callback that stops a run at `step` the way a kill would: mid-way, from inside.
auto ThrowAtStep(int stop_step) {
  return [stop_step](int step, int, double, double) {
    if (step == stop_step) throw std::runtime_error("stopped");
  };
}

// A run stopped between checkpoints (here by an exception from its progress callback, as a kill
// would) leaves no weights where a finished model is looked for, only its checkpoint, which loads
// as a model of the checkpoint's step; the resume then finishes the same model as an unbroken run.
TEST_F(TrainedModel, ARunStoppedMidWayLeavesOnlyItsCheckpointAndResumesToTheSameModel) {
  const std::string whole = Fresh("unbroken"), dir = Fresh("stopped");
  TrainOptions o = SmallOptions(*data_, whole, 200);
  ASSERT_TRUE(Train(o).ok());
  o.out_dir = dir;
  o.on_step = ThrowAtStep(150);
  EXPECT_THROW(Train(o).IgnoreError(), std::runtime_error);
  EXPECT_FALSE(fs::exists(dir + "/model.safetensors"));
  EXPECT_FALSE(fs::exists(dir + "/policy_config.json"));
  EXPECT_FALSE(fs::exists(dir + "/training_log.json"));
  const auto state = nlohmann::json::parse(ReadBytes(dir + "/checkpoint/state.json"));
  EXPECT_EQ(state.at("step").get<int>(), 100);
  auto at_checkpoint = Policy::Load(dir + "/checkpoint");
  ASSERT_TRUE(at_checkpoint.ok()) << at_checkpoint.status();
  o.on_step = nullptr;
  o.resume = true;
  auto r = Train(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->resumed_from, 100);
  EXPECT_EQ(ReadBytes(whole + "/model.safetensors"), ReadBytes(dir + "/model.safetensors"));
  EXPECT_TRUE(fs::exists(dir + "/training_log.json"));
}

// The same for an adapter: its PEFT files appear in the output only when its training finishes.
TEST_F(TrainedModel, AnAdapterStoppedMidWayLeavesNoAdapterFilesInItsOutput) {
  const std::string dir = Fresh("stopped_adapter");
  TrainOptions a = SmallOptions(*shifted_, dir, 200);
  a.backbone_dir = *model_;
  a.adapter_name = "stopped";
  a.rank = 2;
  a.alpha = 4;
  a.on_step = ThrowAtStep(150);
  EXPECT_THROW(Train(a).IgnoreError(), std::runtime_error);
  EXPECT_FALSE(fs::exists(dir + "/" + kAdapterConfigFile));
  EXPECT_FALSE(fs::exists(dir + "/" + kAdapterWeightsFile));
  EXPECT_TRUE(fs::exists(dir + "/checkpoint/" + kAdapterConfigFile));
  a.on_step = nullptr;
  a.resume = true;
  ASSERT_TRUE(Train(a).ok());
  EXPECT_TRUE(fs::exists(dir + "/" + kAdapterConfigFile));
  EXPECT_TRUE(fs::exists(dir + "/training_log.json"));
}

TEST_F(TrainedModel, UnknownLearningRateScheduleIsRejected) {
  TrainOptions o = SmallOptions(*data_, Fresh("bad_schedule"), 10);
  o.lr_schedule = "linear";
  auto r = Train(o);
  ASSERT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(r.status().message(), HasSubstr("\"linear\""));
}

TEST_F(TrainedModel, CosineScheduleFitsTheDataToo) {
  TrainOptions o = SmallOptions(*data_, Fresh("cosine"), 600);
  o.lr_schedule = "cosine";
  auto r = Train(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_LT(r->final_loss, 0.35 * r->first_loss) << r->first_loss << " -> " << r->final_loss;
}

TEST_F(TrainedModel, FlowHeadFitsTheDataAndAnObservationAlwaysGivesTheSameChunk) {
  const std::string dir = Fresh("flow");
  TrainOptions o = SmallOptions(*data_, dir, 800);
  o.model.head = "flow";
  o.model.flow_steps = 8;
  auto r = Train(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_LT(r->final_loss, 0.35 * r->first_loss) << r->first_loss << " -> " << r->final_loss;
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->config().head, "flow");
  Policy& p = **policy;
  const double err = FirstActionError(p, [&p](const InferRequest& q, const InferResult& a) {
    // In a batch with another row, the same request gets the same chunk: its noise is its own.
    auto batch = p.InferBatch({Request(kBaseAdapterId, 0.1), q});
    ASSERT_TRUE(batch[1].ok());
    for (int k = 0; k < 3; ++k)
      for (int d = 0; d < 7; ++d) EXPECT_NEAR(a.chunk[k][d], batch[1]->chunk[k][d], 1e-5);
  });
  // The masked steps' 0.9 is not learned here either; sampling adds a little spread over regression.
  EXPECT_LT(err, 0.2);
}

TEST_F(TrainedModel, ABackboneWithObjectAxesKeepsThemForItsAdaptersAndInfers) {
  const std::string dir = Fresh("axes");
  TrainOptions o = SmallOptions(*data_, dir, 50);
  o.model.object_axes = true;
  ASSERT_TRUE(Train(o).ok());
  TrainOptions a = SmallOptions(*shifted_, dir + "/adapters/shifted", 20);
  a.backbone_dir = dir;
  a.adapter_name = "shifted";
  a.rank = 2;
  a.alpha = 4;
  ASSERT_TRUE(Train(a).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  const ModelConfig& c = (*policy)->config();
  EXPECT_TRUE(c.object_axes);
  EXPECT_EQ(c.FeatureDim(), 15 + ModelConfig::PerObjectFeatures(c.near_field_m) * c.max_objects + 6 + 6 * c.max_objects);
  auto res = (*policy)->Infer(Request("shifted", 0.0));
  ASSERT_TRUE(res.ok()) << res.status();
  EXPECT_EQ(res->chunk.size(), static_cast<size_t>(c.chunk));
}

TEST_F(TrainedModel, ABackboneWithStillStepsTrainsOnDataWithoutTheKeyAndAsksForIt) {
  // The synthetic data has no robot0_eef_still_steps: the trainer counts it from the positions.
  const std::string dir = Fresh("still");
  TrainOptions o = SmallOptions(*data_, dir, 50);
  o.model.still_cap_steps = 10;
  ASSERT_TRUE(Train(o).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->config().still_cap_steps, 10);
  const std::vector<std::string> keys = (*policy)->RequiredLowDimKeys();
  EXPECT_NE(std::find(keys.begin(), keys.end(), "robot0_eef_still_steps"), keys.end());
  InferRequest r = Request(kBaseAdapterId, 0.0);
  auto missing = (*policy)->Infer(r);
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(missing.status().message()), HasSubstr("robot0_eef_still_steps"));
  r.low_dim["robot0_eef_still_steps"] = {3};
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  EXPECT_EQ(res->chunk.size(), static_cast<size_t>((*policy)->config().chunk));
  o.model.obs_mode = "rgb";
  o.out_dir = Fresh("still_rgb");
  auto rgb = Train(o);
  EXPECT_EQ(rgb.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(rgb.status().message()), HasSubstr("still_cap_steps is a low_dim feature"));
}

TEST_F(TrainedModel, AFineTuneStartsFromTheStoredBackboneAndKeepsItsNormalisation) {
  // On the backbone's own data a fine-tune starts where the backbone ended, not where a fresh one starts.
  const std::string dir = Fresh("fine_tune");
  TrainOptions o = SmallOptions(*data_, dir, 100);
  o.init_dir = *model_;
  o.model.hidden = 32;  // ignored: the stored backbone's configuration is the one trained
  auto r = Train(o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_LT(r->first_loss, 0.5 * report_->first_loss) << r->first_loss << " against " << report_->first_loss;
  EXPECT_EQ(r->trainable_parameters, report_->trainable_parameters);
  EXPECT_NE(ReadBytes(dir + "/model.safetensors"), ReadBytes(*model_ + "/model.safetensors"));
  EXPECT_THAT(ReadBytes(dir + "/training_log.json"), HasSubstr(*model_));
  // On shifted actions it keeps the stored normalisation, where a fresh backbone takes the data's.
  const std::string shifted_tune = Fresh("fine_tune_shifted"), shifted_fresh = Fresh("fresh_shifted");
  o = SmallOptions(*shifted_, shifted_tune, 20);
  o.init_dir = *model_;
  ASSERT_TRUE(Train(o).ok());
  o = SmallOptions(*shifted_, shifted_fresh, 20);
  ASSERT_TRUE(Train(o).ok());
  auto stored = ParseModelConfig(ReadBytes(*model_ + "/policy_config.json"), *model_);
  auto tuned = ParseModelConfig(ReadBytes(shifted_tune + "/policy_config.json"), shifted_tune);
  auto fresh = ParseModelConfig(ReadBytes(shifted_fresh + "/policy_config.json"), shifted_fresh);
  ASSERT_TRUE(stored.ok() && tuned.ok() && fresh.ok());
  EXPECT_EQ(tuned->hidden, stored->hidden);
  EXPECT_EQ(tuned->norm.obs_mean, stored->norm.obs_mean);
  EXPECT_EQ(tuned->norm.act_mean, stored->norm.act_mean);
  EXPECT_EQ(tuned->norm.act_std, stored->norm.act_std);
  EXPECT_NE(fresh->norm.act_mean, stored->norm.act_mean);
}

TEST_F(TrainedModel, AFineTuneNeedsABackboneModeAndAStoredBackbone) {
  TrainOptions o = SmallOptions(*data_, Fresh("fine_tune_bad"), 10);
  o.init_dir = Fresh("no_such_model");
  auto missing = Train(o);
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(missing.status().message()), HasSubstr("no_such_model"));
  o.init_dir = *model_;
  o.backbone_dir = *model_;
  o.adapter_name = "x";
  auto adapter = Train(o);
  EXPECT_EQ(adapter.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(adapter.status().message()), HasSubstr("--init is for a backbone"));
}

TEST_F(TrainedModel, UnknownHeadIsRejectedBeforeAnyWork) {
  TrainOptions o = SmallOptions(*data_, Fresh("bad_head"), 10);
  o.model.head = "diffusion";
  auto r = Train(o);
  ASSERT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(r.status().message(), HasSubstr("\"diffusion\""));
  EXPECT_FALSE(fs::exists(o.out_dir + "/model.safetensors"));
}

TEST_F(TrainedModel, AdapterTrainsOnTheFrozenBackboneAndLoads) {
  EXPECT_LT(adapter_report_->final_loss, 0.5 * adapter_report_->first_loss);
  EXPECT_EQ(adapter_report_->trainable_parameters, 4 * ((128 + 64) + (64 + 64) + (64 + 64) + (64 + 21)));
  auto cfg = ReadFileToString(*model_ + "/adapters/shifted/adapter_config.json");
  ASSERT_TRUE(cfg.ok());
  EXPECT_THAT(*cfg, HasSubstr("\"peft_type\": \"LORA\""));
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok()) << policy.status();
  auto list = (*policy)->ListAdapters();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].adapter_id, "shifted");
  EXPECT_EQ(list[0].rank, 4);
  EXPECT_EQ(list[0].instruction, "reach the cube");
  // The adapter learnt the +0.5 shift of the first three action dimensions.
  auto base = (*policy)->Infer(Request(kBaseAdapterId, 0.0));
  auto shifted = (*policy)->Infer(Request("shifted", 0.0));
  ASSERT_TRUE(base.ok() && shifted.ok());
  EXPECT_NEAR(shifted->chunk[0][1] - base->chunk[0][1], 0.5, 0.2);
  // Merged inference matches the unmerged path.
  ASSERT_TRUE((*policy)->Merge("shifted").ok());
  auto merged = (*policy)->Infer(Request("shifted", 0.0));
  ASSERT_TRUE(merged.ok());
  for (int d = 0; d < 7; ++d) EXPECT_NEAR(merged->chunk[0][d], shifted->chunk[0][d], 1e-4);
}

// An adapter with its own action normalisation and zero B: the backbone's normalised output,
// decoded with the adapter's statistics, row by row in a mixed batch.
TEST_F(TrainedModel, EachRowIsDecodedWithItsAdaptersOwnActionNormalisation) {
  const std::string root = Fresh("own_norm_root");
  auto shifted = ReadPeftAdapter(*model_ + "/adapters/shifted");
  ASSERT_TRUE(shifted.ok());
  LoraAdapter zero = *shifted;
  for (auto& [m, f] : zero.modules) std::fill(f.B.begin(), f.B.end(), 0.f);
  PolicyOptions po;
  po.load_all_adapters = false;
  po.adapter_root = root;
  auto policy = Policy::Load(*model_, po);
  ASSERT_TRUE(policy.ok());
  const Normalizer& bb = (*policy)->config().norm;
  zero.config.action_mean = bb.act_mean;
  zero.config.action_std = bb.act_std;
  for (size_t d = 0; d < 3; ++d) {
    zero.config.action_mean[d] += 0.1f;
    zero.config.action_std[d] *= 0.5f;
  }
  ASSERT_TRUE(WritePeftAdapter(root + "/zero_own", zero).ok());
  ASSERT_TRUE((*policy)->LoadAdapter("zero_own", "zero_own").ok());
  InferRequest own = Request("zero_own", 0.1);
  own.instruction = "reach the cube";
  auto out = (*policy)->InferBatch({Request(kBaseAdapterId, 0.1), own});
  ASSERT_TRUE(out[0].ok() && out[1].ok());
  for (int k = 0; k < 3; ++k) {
    for (int d = 0; d < 7; ++d) {
      const double normalised = (out[0]->chunk[k][d] - bb.act_mean[d]) / bb.act_std[d];
      const double want = std::clamp(normalised * zero.config.action_std[d] + zero.config.action_mean[d], -1.0, 1.0);
      if (std::fabs(out[0]->chunk[k][d]) < 0.999) EXPECT_NEAR(out[1]->chunk[k][d], want, 1e-4) << k << "," << d;
    }
  }
  // Statistics for another number of action dimensions do not fit the model.
  zero.config.action_mean.resize(3);
  zero.config.action_std.resize(3);
  ASSERT_TRUE(WritePeftAdapter(root + "/wrong_dims", zero).ok());
  auto wrong = (*policy)->LoadAdapter("wrong_dims", "wrong_dims");
  EXPECT_EQ(wrong.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(wrong.status().message()), HasSubstr("normalises 3 action dimensions but the model has 7"));
  EXPECT_EQ((*policy)->ListAdapters().size(), 1u);
}

TEST_F(TrainedModel, AdapterTrainedWithOwnActionNormalisationStoresItsDataStatistics) {
  const std::string root = Fresh("own_norm_trained");
  TrainOptions a = SmallOptions(*shifted_, root + "/own", 400);
  a.backbone_dir = *model_;
  a.adapter_name = "own";
  a.rank = 4;
  a.alpha = 8;
  a.own_action_norm = true;
  ASSERT_TRUE(Train(a).ok());
  auto stored = ReadPeftAdapter(root + "/own");
  ASSERT_TRUE(stored.ok()) << stored.status();
  PolicyOptions po;
  po.adapter_root = root;
  auto policy = Policy::Load(*model_, po);
  ASSERT_TRUE(policy.ok()) << policy.status();
  const Normalizer& bb = (*policy)->config().norm;
  ASSERT_EQ(stored->config.action_mean.size(), 7u);
  // The same observations with actions 0.5 higher (less where they clip at 1).
  EXPECT_NEAR(stored->config.action_mean[1] - bb.act_mean[1], 0.45, 0.1);
  auto base = (*policy)->Infer(Request(kBaseAdapterId, 0.0));
  auto own = (*policy)->Infer(Request("own", 0.0));
  ASSERT_TRUE(base.ok() && own.ok());
  EXPECT_NEAR(own->chunk[0][1] - base->chunk[0][1], 0.5, 0.2);
  // A backbone has only its own normalisation.
  TrainOptions b = SmallOptions(*data_, Fresh("own_norm_backbone"), 10);
  b.own_action_norm = true;
  EXPECT_EQ(Train(b).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(TrainedModel, BadObservationsGetInvalidArgument) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok());
  InferRequest missing = Request("shifted", 0);
  missing.low_dim.erase("object");
  InferRequest wrong = Request("shifted", 0);
  wrong.low_dim["robot0_eef_pos"] = {1, 2};
  InferRequest nan = Request("shifted", 0);
  nan.low_dim["robot0_gripper_qpos"][1] = std::nan("");
  InferRequest unknown = Request("nope", 0);
  auto results = (*policy)->InferBatch({missing, wrong, nan, unknown, Request("shifted", 0)});
  EXPECT_EQ(results[0].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(results[0].status().message()), HasSubstr("lacks low_dim key 'object'"));
  EXPECT_EQ(results[1].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(results[1].status().message()), HasSubstr("'robot0_eef_pos' has 2 values, expected 3"));
  EXPECT_EQ(results[2].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(results[2].status().message()), HasSubstr("non-finite"));
  EXPECT_EQ(results[3].status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(results[3].status().message()), HasSubstr("adapter 'nope' is not loaded"));
  ASSERT_TRUE(results[4].ok()) << "a valid row in the same batch still runs";
  EXPECT_EQ(results[4]->batch_size, 1);
}

TEST_F(TrainedModel, BadAdapterLoadsLeaveTheRegistryUnchanged) {
  PolicyOptions po;
  po.load_all_adapters = false;
  auto policy = Policy::Load(*model_, po);
  ASSERT_TRUE(policy.ok());
  ASSERT_TRUE((*policy)->LoadAdapter("s", "shifted").ok());
  auto code_of = [&](const std::string& id, const std::string& path, bool replace = false) {
    return (*policy)->LoadAdapter(id, path, replace).status().code();
  };
  EXPECT_EQ(code_of("s", "shifted"), absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(code_of("x", "../../etc"), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(code_of("x", "/etc"), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(code_of("x", "missing"), absl::StatusCode::kNotFound);
  EXPECT_EQ(code_of("base", "shifted"), absl::StatusCode::kInvalidArgument);
  // Corrupt weights, and an adapter whose layers do not fit (hidden 32 instead of 64).
  const std::string root = (*policy)->adapter_root();
  fs::create_directories(root + "/corrupt");
  fs::copy_file(root + "/shifted/adapter_config.json", root + "/corrupt/adapter_config.json",
                fs::copy_options::overwrite_existing);
  std::ofstream(root + "/corrupt/adapter_model.safetensors") << "\x08\0\0\0\0\0\0\0garbage!";
  auto corrupt = (*policy)->LoadAdapter("x", "corrupt");
  EXPECT_EQ(corrupt.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(corrupt.status().message()), HasSubstr("adapter_model.safetensors"));
  LoraAdapter small;
  small.config.r = 2;
  small.config.lora_alpha = 2;
  small.config.target_modules = ModelConfig::LoraTargets();
  small.modules["trunk.fc1"] = LoraFactors{32, 32, std::vector<float>(64, 0.f), std::vector<float>(64, 0.f)};
  ASSERT_TRUE(WritePeftAdapter(root + "/misfit", small).ok());
  auto misfit = (*policy)->LoadAdapter("x", "misfit");
  EXPECT_EQ(misfit.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(misfit.status().message()), HasSubstr("'trunk.fc1' is [out=32, in=32]"));
  small.modules.clear();
  small.modules["obs_enc.fc0"] = LoraFactors{29, 64, std::vector<float>(58, 0.f), std::vector<float>(128, 0.f)};
  small.config.target_modules = {"obs_enc.fc0"};
  ASSERT_TRUE(WritePeftAdapter(root + "/unknown_module", small).ok());
  EXPECT_EQ(code_of("x", "unknown_module"), absl::StatusCode::kFailedPrecondition);
  fs::remove_all(root + "/corrupt");
  fs::remove_all(root + "/misfit");
  fs::remove_all(root + "/unknown_module");
  auto list = (*policy)->ListAdapters();
  ASSERT_EQ(list.size(), 1u);
  EXPECT_EQ(list[0].adapter_id, "s");
  EXPECT_EQ((*policy)->UnloadAdapter("x").code(), absl::StatusCode::kNotFound);
}

TEST_F(TrainedModel, TemporalEnsembleAveragesEveryLiveChunk) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok());
  // Three observations in a row; the chunks each would get on its own.
  std::vector<ActionChunk> chunks;
  std::vector<sim::Observation> obs(3);
  for (int t = 0; t < 3; ++t) {
    InferRequest r = Request(kBaseAdapterId, 0.1 * t);
    obs[t].low_dim = r.low_dim;
    auto res = (*policy)->Infer(r);
    ASSERT_TRUE(res.ok());
    chunks.push_back(res->chunk);
  }
  const double m = 0.5;
  PolicyRunner runner(policy->get(), kBaseAdapterId, "reach the cube");
  runner.SetTemporalEnsemble(m);
  for (int t = 0; t < 3; ++t) {
    auto a = runner.Act(obs[t]);
    ASSERT_TRUE(a.ok());
    // Chunks inferred at steps 0..t are live (chunk size 3); the oldest weighs exp(0).
    for (int d = 0; d < 7; ++d) {
      double sum = 0, total = 0;
      for (int s = 0; s <= t; ++s) {
        const double w = std::exp(-m * s);
        sum += w * chunks[s][t - s][d];
        total += w;
      }
      EXPECT_NEAR((*a)[d], sum / total, 1e-6) << "step " << t << " dim " << d;
    }
  }
  EXPECT_EQ(runner.inferences(), 3);
}

TEST_F(TrainedModel, ConcurrentSessionsOnDifferentAdaptersStayIsolated) {
  auto policy = Policy::Load(*model_);
  ASSERT_TRUE(policy.ok());
  const std::vector<std::string> adapters = {kBaseAdapterId, "shifted", "shifted_r2", "shifted"};
  std::vector<ActionChunk> expected;
  for (size_t s = 0; s < 8; ++s) {
    auto r = (*policy)->Infer(Request(adapters[s % 4], 0.05 * s));
    ASSERT_TRUE(r.ok());
    expected.push_back(r->chunk);
  }
  BatcherOptions bo;
  bo.max_batch = 8;
  bo.max_delay = absl::Milliseconds(2);
  Batcher batcher(policy->get(), bo);
  std::atomic<int> mismatches{0}, errors{0}, max_batch{0};
  std::atomic<bool> stop{false};
  // Meanwhile another adapter is loaded and unloaded over and over: running sessions must not notice.
  std::thread churn([&] {
    while (!stop) {
      (void)(*policy)->LoadAdapter("churn", "shifted_r2", true);
      (void)(*policy)->UnloadAdapter("churn");
    }
  });
  std::vector<std::thread> sessions;
  for (int s = 0; s < 8; ++s) {
    sessions.emplace_back([&, s] {
      for (int i = 0; i < 25; ++i) {
        auto r = batcher.Infer(Request(adapters[s % 4], 0.05 * s));
        if (!r.ok()) {
          ++errors;
          continue;
        }
        max_batch = std::max(max_batch.load(), r->batch_size);
        for (size_t k = 0; k < r->chunk.size(); ++k)
          for (int d = 0; d < 7; ++d)
            if (std::fabs(r->chunk[k][d] - expected[s][k][d]) > 1e-4) ++mismatches;
      }
    });
  }
  for (auto& t : sessions) t.join();
  stop = true;
  churn.join();
  EXPECT_EQ(errors, 0);
  EXPECT_EQ(mismatches, 0);
  EXPECT_GT(max_batch, 1) << "requests from different sessions and adapters shared batches";
}

}  // namespace
}  // namespace flare::policy
