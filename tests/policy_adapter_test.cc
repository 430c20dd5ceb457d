// PEFT adapter directories: round trip, each malformed config or weights file, fit checks against a
// model's layers, and path confinement to the adapter root.
#include "core/policy/adapter.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "core/policy/safetensors.h"

namespace flare::policy {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

LoraAdapter SampleAdapter() {
  LoraAdapter a;
  a.config.r = 2;
  a.config.lora_alpha = 4;
  a.config.target_modules = {"fc0", "head.out"};
  a.config.task_id = "stack_d0";
  a.config.instruction = "stack the red cube on the green cube";
  LoraFactors f;
  f.in = 3;
  f.out = 4;
  f.A = {1, 2, 3, 4, 5, 6};
  f.B = {1, 0, 0, 1, 1, 1, -1, 0.5};
  a.modules["trunk.fc0"] = f;
  f.in = 4;
  f.out = 2;
  f.A = {1, 2, 3, 4, 5, 6, 7, 8};
  f.B = {0.1f, 0.2f, 0.3f, 0.4f};
  a.modules["head.out"] = f;
  return a;
}

std::string FreshDir(const std::string& name) {
  const std::string d = ::testing::TempDir() + "/adapter_test_" + std::to_string(getpid()) + "_" + name;
  fs::remove_all(d);
  return d;
}

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

TEST(AdapterTest, RoundTripKeepsFactorsConfigAndMetadata) {
  const std::string dir = FreshDir("rt");
  ASSERT_TRUE(WritePeftAdapter(dir, SampleAdapter()).ok());
  EXPECT_TRUE(fs::exists(dir + "/adapter_config.json"));
  auto st = ReadSafetensors(dir + "/adapter_model.safetensors");
  ASSERT_TRUE(st.ok());
  EXPECT_EQ(st->tensors.at("base_model.model.trunk.fc0.lora_A.weight").shape, std::vector<int64_t>({2, 3}));
  EXPECT_EQ(st->tensors.at("base_model.model.trunk.fc0.lora_B.weight").shape, std::vector<int64_t>({4, 2}));
  auto back = ReadPeftAdapter(dir);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->config.r, 2);
  EXPECT_DOUBLE_EQ(back->config.scaling(), 2.0);
  EXPECT_EQ(back->config.task_id, "stack_d0");
  EXPECT_EQ(back->config.instruction, "stack the red cube on the green cube");
  EXPECT_EQ(back->modules.at("trunk.fc0").B, SampleAdapter().modules.at("trunk.fc0").B);
  EXPECT_EQ(back->modules.at("head.out").A, SampleAdapter().modules.at("head.out").A);
  EXPECT_EQ(back->ParameterCount(), 6 + 8 + 8 + 4);
}

TEST(AdapterTest, TargetsFollowsPeftSuffixRule) {
  LoraConfig c;
  c.target_modules = {"fc0"};
  EXPECT_TRUE(c.Targets("fc0"));
  EXPECT_TRUE(c.Targets("trunk.fc0"));
  EXPECT_FALSE(c.Targets("trunk.xfc0"));
}

TEST(AdapterTest, MissingDirectoryIsNotFound) {
  EXPECT_EQ(ReadPeftAdapter("/nonexistent/adapter").status().code(), absl::StatusCode::kNotFound);
}

TEST(AdapterTest, MissingWeightsFileIsNotFound) {
  const std::string dir = FreshDir("noweights");
  ASSERT_TRUE(WritePeftAdapter(dir, SampleAdapter()).ok());
  fs::remove(dir + "/adapter_model.safetensors");
  EXPECT_EQ(ReadPeftAdapter(dir).status().code(), absl::StatusCode::kNotFound);
}

struct ConfigCase {
  const char* json;
  const char* message;
};

TEST(AdapterTest, RejectsEachMalformedConfig) {
  const ConfigCase cases[] = {
      {"[]", "not a JSON object"},
      {"{", "not valid JSON"},
      {R"({"peft_type": "IA3", "r": 2, "lora_alpha": 4, "target_modules": ["fc0"]})", "peft_type"},
      {R"({"r": 0, "lora_alpha": 4, "target_modules": ["fc0"]})", "r must be a positive integer"},
      {R"({"r": 2.5, "lora_alpha": 4, "target_modules": ["fc0"]})", "r must be a positive integer"},
      {R"({"r": 2, "lora_alpha": -1, "target_modules": ["fc0"]})", "lora_alpha must be a positive number"},
      {R"({"r": 2, "lora_alpha": 4, "lora_dropout": 1.5, "target_modules": ["fc0"]})", "lora_dropout"},
      {R"({"r": 2, "lora_alpha": 4, "target_modules": []})", "target_modules"},
      {R"({"r": 2, "lora_alpha": 4, "target_modules": ["fc0"], "bias": "all"})", "bias"},
      {R"({"r": 2, "lora_alpha": 4, "target_modules": ["fc0"], "fan_in_fan_out": true})", "fan_in_fan_out"},
  };
  for (const auto& c : cases) {
    auto r = ParseLoraConfig(c.json, "cfg.json");
    ASSERT_FALSE(r.ok()) << c.json;
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << c.json;
    EXPECT_THAT(std::string(r.status().message()), HasSubstr(c.message)) << c.json;
    EXPECT_THAT(std::string(r.status().message()), HasSubstr("cfg.json"));
  }
}

// Rewrites the sample's weights with `edit` applied and expects ReadPeftAdapter to reject them.
void ExpectWeightsRejected(const std::string& name, void (*edit)(SafetensorsFile*), const std::string& message) {
  const std::string dir = FreshDir(name);
  ASSERT_TRUE(WritePeftAdapter(dir, SampleAdapter()).ok());
  auto st = ReadSafetensors(dir + "/adapter_model.safetensors");
  ASSERT_TRUE(st.ok());
  edit(&*st);
  ASSERT_TRUE(WriteSafetensors(dir + "/adapter_model.safetensors", *st).ok());
  auto r = ReadPeftAdapter(dir);
  ASSERT_FALSE(r.ok()) << name;
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << r.status();
  EXPECT_THAT(std::string(r.status().message()), HasSubstr(message));
}

TEST(AdapterTest, RejectsKeyOutsidePeftPattern) {
  ExpectWeightsRejected("badkey", [](SafetensorsFile* f) {
    f->tensors["model.fc0.weight"] = *RawTensor::FromF32({1}, {0});
  }, "does not start with 'base_model.model.'");
}

TEST(AdapterTest, RejectsModuleWithoutLoraB) {
  ExpectWeightsRejected("nob", [](SafetensorsFile* f) {
    f->tensors.erase("base_model.model.trunk.fc0.lora_B.weight");
  }, "module 'trunk.fc0' has lora_A but no lora_B");
}

TEST(AdapterTest, RejectsRankMismatch) {
  ExpectWeightsRejected("rank", [](SafetensorsFile* f) {
    f->tensors["base_model.model.trunk.fc0.lora_A.weight"] = *RawTensor::FromF32({3, 2}, {1, 2, 3, 4, 5, 6});
  }, "lora_A has rank 3 but config r is 2");
}

TEST(AdapterTest, RejectsModuleNotInTargets) {
  ExpectWeightsRejected("target", [](SafetensorsFile* f) {
    f->tensors["base_model.model.enc.lin.lora_A.weight"] = *RawTensor::FromF32({2, 1}, {1, 2});
    f->tensors["base_model.model.enc.lin.lora_B.weight"] = *RawTensor::FromF32({1, 2}, {1, 2});
  }, "module 'enc.lin' is not named by target_modules");
}

TEST(AdapterTest, RejectsCorruptSafetensorsHeader) {
  const std::string dir = FreshDir("corrupt");
  ASSERT_TRUE(WritePeftAdapter(dir, SampleAdapter()).ok());
  WriteText(dir + "/adapter_model.safetensors", std::string("\x10\0\0\0\0\0\0\0{\"a\":", 13));
  auto r = ReadPeftAdapter(dir);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("header length 16 runs past the end"));
}

TEST(AdapterTest, OwnActionNormalisationRoundTripsInTheMetadata) {
  const std::string dir = FreshDir("own_norm");
  LoraAdapter a = SampleAdapter();
  a.config.action_mean = {0.5f, -0.25f};
  a.config.action_std = {0.125f, 2.0f};
  ASSERT_TRUE(WritePeftAdapter(dir, a).ok());
  auto st = ReadSafetensors(dir + "/adapter_model.safetensors");
  ASSERT_TRUE(st.ok());
  EXPECT_EQ(st->metadata.at("flare_action_mean"), "[0.5,-0.25]");
  auto back = ReadPeftAdapter(dir);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->config.action_mean, a.config.action_mean);
  EXPECT_EQ(back->config.action_std, a.config.action_std);
  // Without the keys an adapter uses the backbone's normalisation.
  ASSERT_TRUE(WritePeftAdapter(dir, SampleAdapter()).ok());
  back = ReadPeftAdapter(dir);
  ASSERT_TRUE(back.ok());
  EXPECT_TRUE(back->config.action_mean.empty());
}

TEST(AdapterTest, RejectsMeanWithoutStd) {
  ExpectWeightsRejected("mean_only", [](SafetensorsFile* f) { f->metadata["flare_action_mean"] = "[0, 0]"; },
                        "metadata has flare_action_mean without flare_action_std");
}

TEST(AdapterTest, RejectsNonNumericActionMean) {
  ExpectWeightsRejected("mean_text", [](SafetensorsFile* f) {
    f->metadata["flare_action_mean"] = "[0, \"x\"]";
    f->metadata["flare_action_std"] = "[1, 1]";
  }, "flare_action_mean holds \"x\", not a finite number");
}

TEST(AdapterTest, RejectsActionStatsOfDifferentLengths) {
  ExpectWeightsRejected("norm_len", [](SafetensorsFile* f) {
    f->metadata["flare_action_mean"] = "[0, 0, 0]";
    f->metadata["flare_action_std"] = "[1, 1]";
  }, "flare_action_mean has 3 values but flare_action_std has 2");
}

TEST(AdapterTest, RejectsNonPositiveActionStd) {
  ExpectWeightsRejected("norm_std", [](SafetensorsFile* f) {
    f->metadata["flare_action_mean"] = "[0, 0]";
    f->metadata["flare_action_std"] = "[1, 0]";
  }, "flare_action_std holds 0; every std must be > 0");
}

TEST(AdapterTest, FitCheckNamesUnknownModuleAndShapeMismatch) {
  const LoraAdapter a = SampleAdapter();
  std::map<std::string, std::pair<int64_t, int64_t>> shapes = {{"trunk.fc0", {4, 3}}, {"head.out", {2, 4}}};
  EXPECT_TRUE(CheckAdapterFits(a, shapes).ok());
  shapes["head.out"] = {3, 4};
  auto s = CheckAdapterFits(a, shapes);
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(s.message()), HasSubstr("'head.out' is [out=2, in=4] but the model's layer is [out=3, in=4]"));
  shapes.erase("head.out");
  s = CheckAdapterFits(a, shapes);
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(s.message()), HasSubstr("'head.out' is not a linear layer"));
}

TEST(AdapterTest, PathsOutsideRootAreDenied) {
  const std::string root = FreshDir("root");
  fs::create_directories(root + "/a");
  fs::create_directories(root + "_sibling/b");
  fs::create_symlink(root + "_sibling", root + "/link");
  EXPECT_TRUE(ResolveInsideRoot(root, "a").ok());
  EXPECT_TRUE(ResolveInsideRoot(root, root + "/a").ok());
  EXPECT_EQ(ResolveInsideRoot(root, "../adapter_test_root_sibling/b").status().code(),
            absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveInsideRoot(root, root + "_sibling/b").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveInsideRoot(root, "link/b").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveInsideRoot(root, "/etc").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveInsideRoot(root, "missing").status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace flare::policy
