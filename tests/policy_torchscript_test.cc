// A user's own TorchScript policy served through Policy: the module is scripted in C++ here (no
// Python), saved, and loaded through Policy::Load like any model directory. Its output equals a hand
// computation, a LoRA adapter on a named Linear adds exactly (alpha / r) B A x, malformed modules and
// adapters get precise statuses, and concurrent requests on different adapters stay isolated.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <torch/script.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "core/policy/adapter.h"
#include "core/policy/features.h"
#include "core/policy/policy.h"
#include "nlohmann/json.hpp"

namespace flare::policy {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

constexpr int kChunk = 2;
constexpr double kTokenWeight = 1e-5;

// A fresh directory per test (ctest runs each test in its own process, in parallel), removed after it.
std::vector<std::string>& CreatedDirs() {
  static std::vector<std::string> dirs;
  return dirs;
}
std::string Fresh(const std::string& name) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string dir = absl::StrCat(::testing::TempDir(), "/policy_ts_", getpid(), "_", info->name(), "_", name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  CreatedDirs().push_back(dir);
  return dir;
}

class TorchScriptPolicy : public ::testing::Test {
 protected:
  void TearDown() override {
    std::error_code ec;
    for (const auto& d : CreatedDirs()) fs::remove_all(d, ec);
    CreatedDirs().clear();
  }
};

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream(path) << text;
}

// Seeded small weights, so outputs stay inside the [-1, 1] clip.
torch::Tensor Small(std::vector<int64_t> shape, int seed) {
  torch::manual_seed(seed);
  return torch::randn(shape) * 0.05;
}

// A Linear written out as TorchScript: y = x W^T + b, W [out, in] (nn.Linear's convention).
torch::jit::Module LinearModule(const std::string& type, const torch::Tensor& W, const torch::Tensor& b) {
  torch::jit::Module m(type);
  m.register_parameter("weight", W, false);
  m.register_parameter("bias", b, false);
  m.define(R"(
def forward(self, x):
    return torch.matmul(x, self.weight.t()) + self.bias
)");
  return m;
}

struct UserModel {
  torch::Tensor W, b;  // net.head: [K * 7, F], [K * 7]
};

// UserPolicy.forward(features [B, F], tokens [B, T]) = net.head(features) + 1e-5 sum(tokens), as [B, K, 7].
// `body` replaces forward's body when a test needs a malformed module.
UserModel SaveUserPolicy(const std::string& path, int F, const std::string& forward = "") {
  UserModel u{Small({kChunk * 7, F}, 1), Small({kChunk * 7}, 2)};
  torch::jit::Module net("UserNet");
  net.register_module("head", LinearModule("UserHead", u.W, u.b));
  net.define(R"(
def forward(self, x):
    return self.head.forward(x)
)");
  torch::jit::Module m("UserPolicy");
  m.register_module("net", net);
  m.register_parameter("tok_w", torch::full({1}, kTokenWeight), false);
  m.define(!forward.empty() ? forward : absl::StrReplaceAll(R"(
def forward(self, features, tokens):
    y = self.net.forward(features)
    t = tokens.sum(1, keepdim=True).float() * self.tok_w
    return (y + t).view(features.size(0), K, 7)
)", {{"K", std::to_string(kChunk)}}));
  m.save(path);
  return u;
}

// A "concat" config: robot0_eef_pos (3) then object (up to 14, zero-padded): F = 17.
constexpr int kConcatF = 17;
std::string ConcatConfig(const std::string& extra = "") {
  return absl::StrCat(R"({"format": "torchscript", "chunk": )", kChunk, R"(, "features": "concat",
    "low_dim_keys": [{"key": "robot0_eef_pos", "size": 3}, {"key": "object", "size": 14, "pad": true}])", extra, "}");
}

std::string MakeModel(const std::string& name, UserModel* u, const std::string& config = ConcatConfig()) {
  const std::string dir = Fresh(name);
  *u = SaveUserPolicy(dir + "/model.pt", kConcatF);
  WriteText(dir + "/" + kModelConfigFile, config);
  return dir;
}

InferRequest Request(const std::string& adapter, double x, const std::string& instruction = "stack the red cube") {
  InferRequest r;
  r.adapter_id = adapter;
  r.low_dim["robot0_eef_pos"] = {0.1 + x, -0.2, 0.3 - x};
  r.low_dim["object"] = {0.5, 0.4 * x, 0.02, 0, 0, 0, 1};
  r.instruction = instruction;
  return r;
}

std::vector<double> ConcatFeatures(const InferRequest& r) {
  std::vector<double> f = r.low_dim.at("robot0_eef_pos");
  for (double v : r.low_dim.at("object")) f.push_back(v);
  f.resize(kConcatF, 0.0);
  return f;
}

// The module's output by hand: W f + b + 1e-5 sum(tokens), plus an optional LoRA delta.
std::vector<double> ByHand(const UserModel& u, const std::vector<double>& f, const std::string& instruction,
                           const LoraAdapter* lora = nullptr) {
  const std::vector<int64_t> tok = Tokenize(instruction, 1024, 16);
  double tsum = 0;
  for (int64_t t : tok) tsum += static_cast<double>(t);
  auto W = u.W.accessor<float, 2>();
  auto b = u.b.accessor<float, 1>();
  const int64_t out = u.W.size(0), in = u.W.size(1);
  std::vector<double> y(out);
  for (int64_t o = 0; o < out; ++o) {
    double s = b[o] + static_cast<double>(static_cast<float>(kTokenWeight)) * tsum;
    for (int64_t i = 0; i < in; ++i) s += W[o][i] * f[i];
    y[o] = s;
  }
  if (lora != nullptr) {
    const LoraFactors& fac = lora->modules.at("net.head");
    const int r = lora->config.r;
    std::vector<double> ax(r, 0.0);
    for (int k = 0; k < r; ++k)
      for (int64_t i = 0; i < in; ++i) ax[k] += fac.A[k * in + i] * f[i];
    for (int64_t o = 0; o < out; ++o)
      for (int k = 0; k < r; ++k) y[o] += lora->config.scaling() * fac.B[o * r + k] * ax[k];
  }
  for (double& v : y) v = std::clamp(v, -1.0, 1.0);
  return y;
}

std::vector<double> Flat(const InferResult& res) {
  std::vector<double> out;
  for (const auto& a : res.chunk) out.insert(out.end(), a.begin(), a.end());
  return out;
}

void ExpectNear(const std::vector<double>& got, const std::vector<double>& want, double tol = 1e-5) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], tol) << "element " << i;
}

// A PEFT adapter on `module` with factors A [r, in], B [out, r] from a seed.
LoraAdapter MakeLora(const std::string& module, int64_t in, int64_t out, int r, double alpha, int seed) {
  LoraAdapter a;
  a.config.r = r;
  a.config.lora_alpha = alpha;
  a.config.target_modules = {module};
  a.config.instruction = "stack the red cube";
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(-0.3f, 0.3f);
  LoraFactors f;
  f.in = in;
  f.out = out;
  for (int64_t i = 0; i < r * in; ++i) f.A.push_back(d(rng));
  for (int64_t i = 0; i < out * r; ++i) f.B.push_back(d(rng));
  a.modules[module] = f;
  return a;
}

TEST_F(TorchScriptPolicy, OutputEqualsHandComputation) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_TRUE((*policy)->is_torchscript());
  EXPECT_EQ((*policy)->config().chunk, kChunk);
  EXPECT_EQ((*policy)->config().head, "torchscript");
  EXPECT_THAT((*policy)->RequiredLowDimKeys(), ::testing::ElementsAre("robot0_eef_pos", "object"));
  for (double x : {-0.3, 0.0, 0.4}) {
    InferRequest r = Request(kBaseAdapterId, x);
    auto res = (*policy)->Infer(r);
    ASSERT_TRUE(res.ok()) << res.status();
    ASSERT_EQ(res->chunk.size(), static_cast<size_t>(kChunk));
    ExpectNear(Flat(*res), ByHand(u, ConcatFeatures(r), r.instruction));
  }
}

TEST_F(TorchScriptPolicy, NormalisationIsAppliedToFeaturesAndActions) {
  std::vector<double> obs_mean(kConcatF), obs_std(kConcatF);
  for (int i = 0; i < kConcatF; ++i) obs_mean[i] = 0.01 * i, obs_std[i] = 1.0 + 0.1 * i;
  const std::vector<double> act_mean = {0.1, -0.1, 0, 0, 0, 0, 0.2}, act_std = {0.5, 0.5, 0.5, 1, 1, 1, 2};
  nlohmann::json norm = {{"obs_mean", obs_mean}, {"obs_std", obs_std}, {"act_mean", act_mean}, {"act_std", act_std}};
  UserModel u;
  const std::string dir = MakeModel("m", &u, ConcatConfig(absl::StrCat(R"(, "normalization": )", norm.dump())));
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request(kBaseAdapterId, 0.2);
  std::vector<double> f = ConcatFeatures(r);
  for (int i = 0; i < kConcatF; ++i) f[i] = (f[i] - obs_mean[i]) / obs_std[i];
  // ByHand clips at the end; with these small weights nothing reaches the clip before de-normalising.
  std::vector<double> want = ByHand(u, f, r.instruction);
  for (size_t i = 0; i < want.size(); ++i) want[i] = std::clamp(want[i] * act_std[i % 7] + act_mean[i % 7], -1.0, 1.0);
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  ExpectNear(Flat(*res), want);
}

TEST_F(TorchScriptPolicy, FlareLowDimFeaturesFeedTheModule) {
  const std::string dir = Fresh("m");
  ModelConfig c;
  c.max_objects = 1;
  const int F = c.FeatureDim();
  UserModel u = SaveUserPolicy(dir + "/model.pt", F);
  WriteText(dir + "/" + kModelConfigFile,
            absl::StrCat(R"({"format": "torchscript", "chunk": )", kChunk, R"(, "max_objects": 1})"));
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request(kBaseAdapterId, 0.1);
  r.low_dim["robot0_eef_quat"] = {0, 0, 0.2, 0.98};
  r.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
  auto f = LowDimFeatures(r.low_dim, 1);
  ASSERT_TRUE(f.ok()) << f.status();
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  ExpectNear(Flat(*res), ByHand(u, std::vector<double>(f->begin(), f->end()), r.instruction));
  EXPECT_THAT((*policy)->RequiredLowDimKeys(), ::testing::Contains("robot0_gripper_qpos"));
}

// near_field_m and object_axes give a TorchScript module the same features as a native model.
TEST_F(TorchScriptPolicy, FlareLowDimNearFieldAndTiltFeaturesFeedTheModule) {
  const std::string dir = Fresh("m");
  ModelConfig c;
  c.max_objects = 1;
  c.near_field_m = 0.02;
  c.object_axes = true;
  const int F = c.FeatureDim();
  ASSERT_EQ(F, 15 + 19 + 6 + 6);
  UserModel u = SaveUserPolicy(dir + "/model.pt", F);
  WriteText(dir + "/" + kModelConfigFile, absl::StrCat(R"({"format": "torchscript", "chunk": )", kChunk,
                                                       R"(, "max_objects": 1, "near_field_m": 0.02, "object_axes": true})"));
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->config().FeatureDim(), F);
  InferRequest r = Request(kBaseAdapterId, 0.1);
  r.low_dim["robot0_eef_quat"] = {0, 0, 0.2, 0.98};
  r.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
  auto f = LowDimFeatures(r.low_dim, 1, 0.02, true);
  ASSERT_TRUE(f.ok()) << f.status();
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  ExpectNear(Flat(*res), ByHand(u, std::vector<double>(f->begin(), f->end()), r.instruction));
}

TEST_F(TorchScriptPolicy, LoraAdapterAddsScaledLowRankUpdateOfTheNamedLinear) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  const LoraAdapter lora = MakeLora("net.head", kConcatF, kChunk * 7, 2, 6.0, 7);  // scaling 3
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/grasp", lora).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  auto info = (*policy)->GetAdapter("grasp");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->memory_bytes, static_cast<int64_t>(kChunk * 7 * kConcatF * sizeof(float)));
  InferRequest r = Request("grasp", 0.1);
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  ExpectNear(Flat(*res), ByHand(u, ConcatFeatures(r), r.instruction, &lora));
  // The base module keeps its weights, and the update is visible (not hidden by the clip).
  auto base = (*policy)->Infer(Request(kBaseAdapterId, 0.1));
  ASSERT_TRUE(base.ok());
  ExpectNear(Flat(*base), ByHand(u, ConcatFeatures(r), r.instruction));
  double max_delta = 0;
  int unclipped = 0;
  for (size_t i = 0; i < Flat(*res).size(); ++i) {
    max_delta = std::max(max_delta, std::fabs(Flat(*res)[i] - Flat(*base)[i]));
    unclipped += std::fabs(Flat(*res)[i]) < 1.0;
  }
  EXPECT_GT(max_delta, 0.05);
  EXPECT_GT(unclipped, 7);
  // Merge / Unmerge are no-ops for TorchScript adapters (always merged) but still check the id.
  EXPECT_TRUE((*policy)->Merge("grasp").ok());
  EXPECT_EQ((*policy)->Merge("nope").code(), absl::StatusCode::kNotFound);
}

TEST_F(TorchScriptPolicy, AdapterInstructionIsUsedWhenTheRequestHasNone) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  LoraAdapter lora = MakeLora("net.head", kConcatF, kChunk * 7, 2, 2.0, 3);
  lora.config.instruction = "open the drawer";
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/drawer", lora).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest r = Request("drawer", 0.0, "");
  auto res = (*policy)->Infer(r);
  ASSERT_TRUE(res.ok()) << res.status();
  ExpectNear(Flat(*res), ByHand(u, ConcatFeatures(r), "open the drawer", &lora));
}

TEST_F(TorchScriptPolicy, ForwardWithOneArgumentIsInvalidArgument) {
  const std::string dir = Fresh("m");
  SaveUserPolicy(dir + "/model.pt", kConcatF, R"(
def forward(self, features):
    return self.net.forward(features)
)");
  WriteText(dir + "/" + kModelConfigFile, ConcatConfig());
  auto policy = Policy::Load(dir);
  ASSERT_EQ(policy.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(policy.status().message(), HasSubstr("forward has the signature"));
  EXPECT_THAT(policy.status().message(), HasSubstr("tokens: Tensor[B, T] int64"));
}

TEST_F(TorchScriptPolicy, ForwardWithANonTensorArgumentIsInvalidArgument) {
  const std::string dir = Fresh("m");
  SaveUserPolicy(dir + "/model.pt", kConcatF, R"(
def forward(self, features, tokens: int):
    return self.net.forward(features).view(features.size(0), 2, 7)
)");
  WriteText(dir + "/" + kModelConfigFile, ConcatConfig());
  auto policy = Policy::Load(dir);
  ASSERT_EQ(policy.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(policy.status().message(), HasSubstr("int tokens"));
}

TEST_F(TorchScriptPolicy, ForwardReturningAFlatChunkIsInvalidArgument) {
  const std::string dir = Fresh("m");
  SaveUserPolicy(dir + "/model.pt", kConcatF, R"(
def forward(self, features, tokens):
    return self.net.forward(features)
)");
  WriteText(dir + "/" + kModelConfigFile, ConcatConfig());
  auto policy = Policy::Load(dir);
  ASSERT_EQ(policy.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(policy.status().message(), HasSubstr("probe batch"));
  EXPECT_THAT(policy.status().message(), HasSubstr("[2, 14]"));
  EXPECT_THAT(policy.status().message(), HasSubstr("expected [2, 2, 7]"));
}

TEST_F(TorchScriptPolicy, FeatureSizeTheModuleRejectsIsInvalidArgument) {
  const std::string dir = Fresh("m");
  SaveUserPolicy(dir + "/model.pt", kConcatF + 1);  // the head expects 18 features, the config gives 17
  WriteText(dir + "/" + kModelConfigFile, ConcatConfig());
  auto policy = Policy::Load(dir);
  ASSERT_EQ(policy.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(policy.status().message(), HasSubstr("F = 17"));
}

TEST_F(TorchScriptPolicy, MissingModuleFileIsNotFoundAndGarbageIsInvalidArgument) {
  const std::string dir = Fresh("m");
  WriteText(dir + "/" + kModelConfigFile, ConcatConfig());
  auto missing = Policy::Load(dir);
  ASSERT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr("model.pt"));
  WriteText(dir + "/model.pt", "not a zip archive");
  auto garbage = Policy::Load(dir);
  ASSERT_EQ(garbage.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(garbage.status().message(), HasSubstr("not a loadable TorchScript archive"));
}

TEST_F(TorchScriptPolicy, MalformedConfigNamesTheField) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  struct Case {
    std::string config, needle;
  };
  for (const Case& c : std::vector<Case>{
           {R"({"format": "torchscript"})", "chunk is required"},
           {R"({"format": "torchscript", "chunk": 0})", "chunk must be an integer in [1, 128]"},
           {R"({"format": "torchscript", "chunk": 2, "features": "rgb"})", "features must be"},
           {R"({"format": "torchscript", "chunk": 2, "features": "concat"})", "needs low_dim_keys"},
           {R"({"format": "torchscript", "chunk": 2, "module_file": "../x.pt"})", "plain file name"},
           {R"({"format": "torchscript", "chunk": 2, "chunks": 3})", "unknown field 'chunks'"},
           {R"({"format": "torchscript", "chunk": 2, "near_field_m": -0.1})", "near_field_m must be a number in [0, 1]"},
           {R"({"format": "torchscript", "chunk": 2, "object_axes": 1})", "object_axes must be true or false"},
           {ConcatConfig(R"(, "object_axes": true)"), "object_axes is only for features \"flare_low_dim\""},
           {ConcatConfig(R"(, "normalization": {"obs_mean": [0]})"), "normalization.obs_mean must be a list of 17"},
       }) {
    WriteText(dir + "/" + kModelConfigFile, c.config);
    auto policy = Policy::Load(dir);
    ASSERT_EQ(policy.status().code(), absl::StatusCode::kInvalidArgument) << c.config;
    EXPECT_THAT(policy.status().message(), HasSubstr(c.needle)) << c.config;
    EXPECT_THAT(policy.status().message(), HasSubstr(kModelConfigFile));
  }
}

TEST_F(TorchScriptPolicy, AdapterNamingAMissingWeightIsFailedPrecondition) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/bad", MakeLora("net.fc9", kConcatF, kChunk * 7, 2, 4, 1)).ok());
  auto info = (*policy)->LoadAdapter("bad", "bad");
  ASSERT_EQ(info.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(info.status().message(), HasSubstr("no 2-D parameter 'net.fc9.weight'"));
  // tok_w is a parameter but not a Linear weight.
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/tok", MakeLora("tok_w", 1, 1, 1, 1, 1)).ok());
  EXPECT_EQ((*policy)->LoadAdapter("tok", "tok").status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE((*policy)->ListAdapters().empty());
}

TEST_F(TorchScriptPolicy, AdapterShapeMismatchIsFailedPrecondition) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/wide", MakeLora("net.head", kConcatF + 3, kChunk * 7, 2, 4, 1)).ok());
  auto info = (*policy)->LoadAdapter("wide", "wide");
  ASSERT_EQ(info.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(info.status().message(), HasSubstr("'net.head' is [out=14, in=20]"));
  EXPECT_THAT(info.status().message(), HasSubstr("[out=14, in=17]"));
  EXPECT_TRUE((*policy)->ListAdapters().empty());
}

TEST_F(TorchScriptPolicy, BadObservationIsInvalidArgumentNamingTheKey) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  InferRequest missing = Request(kBaseAdapterId, 0);
  missing.low_dim.erase("object");
  InferRequest wrong = Request(kBaseAdapterId, 0);
  wrong.low_dim["robot0_eef_pos"] = {1, 2};
  InferRequest too_many = Request(kBaseAdapterId, 0);
  too_many.low_dim["object"].resize(21, 0.0);
  InferRequest nan = Request(kBaseAdapterId, 0);
  nan.low_dim["robot0_eef_pos"][1] = std::nan("");
  auto results = (*policy)->InferBatch({missing, wrong, too_many, nan, Request(kBaseAdapterId, 0), Request("nope", 0)});
  ASSERT_EQ(results.size(), 6u);
  EXPECT_EQ(results[0].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(results[0].status().message(), HasSubstr("lacks low_dim key 'object'"));
  EXPECT_THAT(results[1].status().message(), HasSubstr("'robot0_eef_pos' has 2 values, expected 3"));
  EXPECT_THAT(results[2].status().message(), HasSubstr("'object' has 21 values, expected at most 14"));
  EXPECT_THAT(results[3].status().message(), HasSubstr("non-finite"));
  EXPECT_TRUE(results[4].ok()) << results[4].status();
  EXPECT_EQ(results[5].status().code(), absl::StatusCode::kNotFound);
}

TEST_F(TorchScriptPolicy, MixedAdapterBatchEqualsSeparateRuns) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/a", MakeLora("net.head", kConcatF, kChunk * 7, 2, 4, 11)).ok());
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/b", MakeLora("net.head", kConcatF, kChunk * 7, 4, 4, 12)).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  std::vector<InferRequest> batch = {Request("a", 0.1), Request(kBaseAdapterId, 0.2), Request("b", 0.3),
                                     Request("a", 0.4)};
  auto mixed = (*policy)->InferBatch(batch);
  for (size_t i = 0; i < batch.size(); ++i) {
    ASSERT_TRUE(mixed[i].ok()) << mixed[i].status();
    EXPECT_EQ(mixed[i]->batch_size, 4);
    auto alone = (*policy)->Infer(batch[i]);
    ASSERT_TRUE(alone.ok());
    ExpectNear(Flat(*mixed[i]), Flat(*alone), 1e-6);
  }
}

TEST_F(TorchScriptPolicy, ConcurrentRequestsOnDifferentAdaptersStayIsolated) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  std::vector<LoraAdapter> loras = {MakeLora("net.head", kConcatF, kChunk * 7, 2, 4, 21),
                                    MakeLora("net.head", kConcatF, kChunk * 7, 3, 3, 22)};
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/a", loras[0]).ok());
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/b", loras[1]).ok());
  auto policy = Policy::Load(dir);
  ASSERT_TRUE(policy.ok()) << policy.status();
  const std::vector<std::string> ids = {kBaseAdapterId, "a", "b"};
  std::vector<std::vector<std::vector<double>>> want(ids.size());
  for (size_t a = 0; a < ids.size(); ++a) {
    for (int k = 0; k < 5; ++k) {
      InferRequest r = Request(ids[a], 0.1 * k);
      want[a].push_back(ByHand(u, ConcatFeatures(r), r.instruction, a == 0 ? nullptr : &loras[a - 1]));
    }
  }
  std::atomic<int> mismatches{0}, failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 6; ++t) {
    threads.emplace_back([&, t] {
      const size_t a = t % ids.size();
      for (int it = 0; it < 40; ++it) {
        const int k = it % 5;
        auto res = (*policy)->Infer(Request(ids[a], 0.1 * k));
        if (!res.ok()) {
          ++failures;
          continue;
        }
        const std::vector<double> got = Flat(*res);
        for (size_t i = 0; i < got.size(); ++i)
          if (std::fabs(got[i] - want[a][k][i]) > 1e-5) {
            ++mismatches;
            break;
          }
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(mismatches.load(), 0);
}

TEST_F(TorchScriptPolicy, UnloadAndReplaceAtRunTime) {
  UserModel u;
  const std::string dir = MakeModel("m", &u);
  const LoraAdapter l1 = MakeLora("net.head", kConcatF, kChunk * 7, 2, 4, 31);
  const LoraAdapter l2 = MakeLora("net.head", kConcatF, kChunk * 7, 2, 4, 32);
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/v1", l1).ok());
  ASSERT_TRUE(WritePeftAdapter(dir + "/adapters/v2", l2).ok());
  PolicyOptions o;
  o.load_all_adapters = false;
  auto policy = Policy::Load(dir, o);
  ASSERT_TRUE(policy.ok()) << policy.status();
  ASSERT_TRUE((*policy)->LoadAdapter("skill", "v1").ok());
  InferRequest r = Request("skill", 0.2);
  ExpectNear(Flat(*(*policy)->Infer(r)), ByHand(u, ConcatFeatures(r), r.instruction, &l1));
  ASSERT_TRUE((*policy)->LoadAdapter("skill", "v2", /*replace=*/true).ok());
  ExpectNear(Flat(*(*policy)->Infer(r)), ByHand(u, ConcatFeatures(r), r.instruction, &l2));
  ASSERT_TRUE((*policy)->UnloadAdapter("skill").ok());
  EXPECT_EQ((*policy)->Infer(r).status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace flare::policy
