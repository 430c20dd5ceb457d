// LoRA on the network's linear layers: merged and unmerged agree, a zero B changes nothing, the
// alpha / r scaling, exact unmerge, and per-row adapters in one batch equal separate runs.
#include <gtest/gtest.h>

#include "core/policy/vla_net.h"

namespace flare::policy::internal {
namespace {

ModelConfig SmallConfig() {
  ModelConfig c;
  c.hidden = 32;
  c.lang_dim = 16;
  c.lang_heads = 2;
  c.vocab_size = 64;
  c.max_tokens = 8;
  c.chunk = 4;
  c.max_objects = 2;
  return c;
}

TorchAdapter RandomAdapter(const VlaNet& net, int r, double alpha, uint64_t seed) {
  torch::manual_seed(seed);
  TorchAdapter a = NewTrainableAdapter(net, ModelConfig::LoraTargets(), r, alpha, 0.0);
  torch::NoGradGuard g;
  for (auto& [m, w] : a.modules) w.B.copy_(torch::randn(w.B.sizes()) * 0.1);
  return a;
}

struct Inputs {
  torch::Tensor x, lang;
};

Inputs MakeInputs(const VlaNet& net, int64_t batch) {
  torch::manual_seed(7);
  const ModelConfig& c = net.config();
  torch::Tensor tokens = torch::randint(1, c.vocab_size, {batch, c.max_tokens}, torch::kLong);
  torch::NoGradGuard g;
  return {torch::randn({batch, c.FeatureDim()}), net.EncodeInstruction(tokens)};
}

TEST(LoraTest, MergedAndUnmergedGiveTheSameOutput) {
  torch::manual_seed(1);
  VlaNet net(SmallConfig());
  const TorchAdapter a = RandomAdapter(net, 4, 8, 2);
  const Inputs in = MakeInputs(net, 5);
  torch::NoGradGuard g;
  const torch::Tensor unmerged = net.Forward(in.x, in.lang, {{&a, {}}}, false);
  net.Merge(&a);
  const torch::Tensor merged = net.Forward(in.x, in.lang, {{&a, {}}}, false);
  EXPECT_TRUE(torch::allclose(unmerged, merged, 1e-4, 1e-5)) << (unmerged - merged).abs().max().item<float>();
  const torch::Tensor base = net.Forward(in.x, in.lang, {}, false);
  EXPECT_GT((base - merged).abs().max().item<float>(), 1e-3) << "the adapter must change the output";
}

TEST(LoraTest, UnmergeRestoresTheBaseExactly) {
  torch::manual_seed(1);
  VlaNet net(SmallConfig());
  const TorchAdapter a = RandomAdapter(net, 4, 8, 2);
  const Inputs in = MakeInputs(net, 3);
  torch::NoGradGuard g;
  const torch::Tensor before = net.Forward(in.x, in.lang, {}, false);
  net.Merge(&a);
  net.Unmerge();
  EXPECT_TRUE(torch::equal(before, net.Forward(in.x, in.lang, {}, false)));
  EXPECT_EQ(net.merged(), nullptr);
}

TEST(LoraTest, ZeroInitialisedBLeavesTheBaseOutputUnchanged) {
  torch::manual_seed(1);
  VlaNet net(SmallConfig());
  const TorchAdapter fresh = NewTrainableAdapter(net, ModelConfig::LoraTargets(), 8, 16, 0.0);
  const Inputs in = MakeInputs(net, 4);
  torch::NoGradGuard g;
  EXPECT_TRUE(torch::equal(net.Forward(in.x, in.lang, {}, false), net.Forward(in.x, in.lang, {{&fresh, {}}}, false)));
  for (const auto& [m, w] : fresh.modules) EXPECT_GT(w.A.abs().sum().item<float>(), 0) << m << ": A is random";
}

TEST(LoraTest, DeltaScalesWithAlphaOverRank) {
  torch::manual_seed(3);
  const torch::Tensor x = torch::randn({6, 10}), W = torch::randn({5, 10}), b = torch::randn({5});
  TorchAdapter a;
  a.r = 2;
  a.scaling = 1.0;
  a.modules["m"] = {torch::randn({2, 10}), torch::randn({5, 2})};
  TorchAdapter a3 = a;
  a3.scaling = 3.0;  // alpha 6, r 2
  const torch::Tensor base = torch::addmm(b, x, W.t());
  const torch::Tensor d1 = LoraLinear(x, W, b, "m", {{&a, {}}}, false) - base;
  const torch::Tensor d3 = LoraLinear(x, W, b, "m", {{&a3, {}}}, false) - base;
  EXPECT_TRUE(torch::allclose(d3, 3 * d1, 1e-4, 1e-5));
  const torch::Tensor expected = torch::matmul(torch::matmul(x, a.modules["m"].A.t()), a.modules["m"].B.t());
  EXPECT_TRUE(torch::allclose(d1, expected, 1e-4, 1e-5));
  // A module the adapter does not adapt is the plain linear.
  EXPECT_TRUE(torch::equal(LoraLinear(x, W, b, "other", {{&a, {}}}, false), base));
}

TEST(LoraTest, PerRowAdaptersInOneBatchEqualSeparateRuns) {
  torch::manual_seed(1);
  VlaNet net(SmallConfig());
  const TorchAdapter a = RandomAdapter(net, 4, 8, 2);
  const TorchAdapter b = RandomAdapter(net, 2, 2, 3);
  const Inputs in = MakeInputs(net, 6);
  torch::NoGradGuard g;
  // Rows 0, 3 use a; rows 1, 4 use b; rows 2, 5 the bare backbone.
  const torch::Tensor mixed = net.Forward(in.x, in.lang,
                                          {{&a, torch::tensor({0, 3}, torch::kLong)}, {&b, torch::tensor({1, 4}, torch::kLong)}},
                                          false);
  const torch::Tensor only_a = net.Forward(in.x, in.lang, {{&a, {}}}, false);
  const torch::Tensor only_b = net.Forward(in.x, in.lang, {{&b, {}}}, false);
  const torch::Tensor base = net.Forward(in.x, in.lang, {}, false);
  for (int r : {0, 3}) EXPECT_TRUE(torch::allclose(mixed[r], only_a[r], 1e-4, 1e-5)) << r;
  for (int r : {1, 4}) EXPECT_TRUE(torch::allclose(mixed[r], only_b[r], 1e-4, 1e-5)) << r;
  for (int r : {2, 5}) EXPECT_TRUE(torch::allclose(mixed[r], base[r], 1e-4, 1e-5)) << r;
  // While a is merged, a mixed batch still takes the unmerged path for every row.
  net.Merge(&a);
  const torch::Tensor mixed_merged = net.Forward(
      in.x, in.lang, {{&a, torch::tensor({0, 3}, torch::kLong)}, {&b, torch::tensor({1, 4}, torch::kLong)}}, false);
  EXPECT_TRUE(torch::allclose(mixed, mixed_merged, 1e-5, 1e-6));
}

TEST(LoraTest, SafetensorsRoundTripOfTheNetwork) {
  torch::manual_seed(1);
  VlaNet net(SmallConfig());
  torch::manual_seed(99);
  VlaNet other(SmallConfig());
  ASSERT_TRUE(other.FromSafetensors(net.ToSafetensors()).ok());
  const Inputs in = MakeInputs(net, 2);
  torch::NoGradGuard g;
  EXPECT_TRUE(torch::equal(net.Forward(in.x, in.lang, {}, false), other.Forward(in.x, in.lang, {}, false)));
  SafetensorsFile f = net.ToSafetensors();
  f.tensors.erase("head.out.bias");
  auto s = other.FromSafetensors(f);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(std::string(s.message()).find("head.out.bias"), std::string::npos);
}

}  // namespace
}  // namespace flare::policy::internal
