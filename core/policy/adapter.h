// LoRA adapters in Hugging Face PEFT's on-disk layout, with no tensor library:
//   <dir>/adapter_config.json         {"peft_type": "LORA", "r", "lora_alpha", "lora_dropout",
//                                      "target_modules": [...], "bias": "none", "fan_in_fan_out": false, ...}
//   <dir>/adapter_model.safetensors   base_model.model.<module path>.lora_A.weight  [r, in]
//                                     base_model.model.<module path>.lora_B.weight  [out, r]
// The adapted layer computes  y = W x + b + (alpha / r) * B (A x).  FLARE's own facts about an adapter
// (task, reset object, instruction, and an optional action normalisation of its own) travel in the
// safetensors "__metadata__" block, which PEFT ignores.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace flare::policy {

inline constexpr char kAdapterConfigFile[] = "adapter_config.json";
inline constexpr char kAdapterWeightsFile[] = "adapter_model.safetensors";

struct LoraConfig {
  int r = 8;
  double lora_alpha = 16;
  double lora_dropout = 0.0;
  std::vector<std::string> target_modules;  // module names or suffixes, PEFT's matching rule
  std::string base_model_name_or_path;
  // FLARE metadata (stored in the safetensors metadata).
  std::string task_id;
  std::string reset_object;
  std::string instruction;
  // The adapter's own action normalisation (empty: the backbone's). A skill whose motions the
  // backbone's data never held (a reset skill that tilts the hand) is trained and decoded with the
  // statistics of its own data, so the adapted network's outputs stay near unit scale. Stored as
  // JSON arrays under "flare_action_mean" / "flare_action_std".
  std::vector<float> action_mean, action_std;

  double scaling() const { return lora_alpha / r; }
  // PEFT's rule for a list of names: a module matches when its path equals a target or ends with
  // "." + target.
  bool Targets(const std::string& module_path) const;
};

// The two low-rank factors of one adapted linear layer, row-major float32.
struct LoraFactors {
  int64_t in = 0, out = 0;
  std::vector<float> A;  // [r, in]
  std::vector<float> B;  // [out, r]
};

struct LoraAdapter {
  LoraConfig config;
  std::map<std::string, LoraFactors> modules;  // by module path, e.g. "trunk.fc0"
  int64_t ParameterCount() const;
};

// Parses adapter_config.json text. INVALID_ARGUMENT naming the field: not an object, peft_type other
// than "LORA", r not a positive integer, lora_alpha not a positive number, lora_dropout outside [0, 1),
// target_modules not a non-empty list of strings, bias other than "none", fan_in_fan_out true.
absl::StatusOr<LoraConfig> ParseLoraConfig(const std::string& json_text, const std::string& source);
std::string LoraConfigToJson(const LoraConfig& config);

// Reads an adapter directory. NOT_FOUND when the directory or either file is missing; INVALID_ARGUMENT
// for a malformed config or safetensors file, a key outside PEFT's pattern, a module with only one of
// lora_A / lora_B, a non-2-D or non-float factor, a rank that differs from config.r, A and B that
// disagree, or a module that target_modules does not name; an action normalisation that is not a pair
// of equally long arrays of finite numbers with every std > 0. Messages name the file and the key.
absl::StatusOr<LoraAdapter> ReadPeftAdapter(const std::string& dir);
// Creates `dir` if needed and writes both files atomically. INVALID_ARGUMENT when the factors do not
// match config.r or their declared sizes.
absl::Status WritePeftAdapter(const std::string& dir, const LoraAdapter& adapter);

// Checks an adapter against the linear layers a model offers (module path -> {out, in}).
// FAILED_PRECONDITION naming the module: a module the model lacks or whose shape differs.
absl::Status CheckAdapterFits(const LoraAdapter& adapter,
                              const std::map<std::string, std::pair<int64_t, int64_t>>& linear_shapes);

// Resolves `path` (absolute, or relative to `root`) to a canonical directory inside `root`.
// PERMISSION_DENIED when it lies outside the root (.., symlinks out, absolute paths elsewhere);
// NOT_FOUND when it does not exist.
absl::StatusOr<std::string> ResolveInsideRoot(const std::string& root, const std::string& path);

}  // namespace flare::policy
