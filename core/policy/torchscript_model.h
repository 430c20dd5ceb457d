// Serving a user's own TorchScript policy (internal to core/policy; no libtorch in this header: only
// torchscript_model.cc includes torch/script.h).
//
// The contract (docs/policy.md, "A user's own TorchScript model"):
//   <model>/policy_config.json  {"format": "torchscript", "module_file": "model.pt", "chunk": K,
//                                "features": "flare_low_dim" | "concat", ...}
//   <model>/model.pt            torch.jit.save'd module whose method is
//                               forward(self, features: Tensor[B, F] float32, tokens: Tensor[B, T] int64)
//                                   -> Tensor[B, K, 7]
// LoRA adapters (PEFT layout) name module paths of the scripted module; `<path>.weight` must be a 2-D
// parameter [out, in] used as nn.Linear does (y = x W^T + b). Each adapter gets its own copy of the
// module whose adapted weights are merged (W + (alpha / r) B A) and whose other tensors are shared with
// the base module, so requests on different adapters run concurrently without swapping weights.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/policy/adapter.h"
#include "core/policy/features.h"

namespace flare::policy::internal {

inline constexpr char kTorchScriptFormat[] = "torchscript";

// One low_dim key of a "concat" feature spec: `size` values, in order. With `pad`, fewer values are
// accepted and zero-padded to `size` (the simulator's `object` key has 7 values per object present).
struct LowDimKeySpec {
  std::string key;
  int size = 0;
  bool pad = false;
};

struct TorchScriptConfig {
  std::string module_file = "model.pt";
  // "flare_low_dim": LowDimFeatures(observation, max_objects) (F = 15 + 16 max_objects);
  // "concat": the listed keys' raw values, concatenated (F = sum of sizes).
  std::string features = "flare_low_dim";
  std::vector<LowDimKeySpec> keys;
  bool normalize = false;  // whether `model.norm` holds normalisation (else features and actions are raw)
  ModelConfig model;       // chunk, action_dim, max_objects, vocab_size, max_tokens, norm; head "torchscript"
  int feature_dim = 0;
};

// True when the policy_config.json text is an object with "format": "torchscript".
bool IsTorchScriptConfig(const std::string& json_text);
// INVALID_ARGUMENT naming the field and the value, with `source` (the file) in the message.
absl::StatusOr<TorchScriptConfig> ParseTorchScriptConfig(const std::string& json_text, const std::string& source);

class TorchScriptAdapter;  // an adapter's merged copy of the module

class TorchScriptModel {
 public:
  // Loads <model_dir>/<module_file> for `config`. NOT_FOUND when the file is missing; INVALID_ARGUMENT
  // when it is no TorchScript archive, forward's schema is not (features, tokens) -> Tensor, or a probe
  // batch of 2 rows does not return [2, K, 7] floats.
  static absl::StatusOr<std::unique_ptr<TorchScriptModel>> Load(const std::string& model_dir,
                                                                const TorchScriptConfig& config);
  ~TorchScriptModel();
  TorchScriptModel(const TorchScriptModel&) = delete;
  TorchScriptModel& operator=(const TorchScriptModel&) = delete;

  const TorchScriptConfig& spec() const { return spec_; }
  std::vector<std::string> RequiredLowDimKeys() const;
  // Every 2-D parameter named `<path>.weight`: path -> {out, in}.
  std::map<std::string, std::pair<int64_t, int64_t>> LinearShapes() const;

  // The raw (unnormalised) feature row. INVALID_ARGUMENT naming the key: missing, wrong size, non-finite.
  absl::StatusOr<std::vector<float>> Features(const std::map<std::string, std::vector<double>>& low_dim) const;

  // FAILED_PRECONDITION naming the module: no 2-D parameter `<path>.weight`, or a shape that differs.
  absl::StatusOr<std::shared_ptr<const TorchScriptAdapter>> MakeAdapter(const LoraAdapter& adapter) const;
  static int64_t MemoryBytes(const TorchScriptAdapter& adapter);

  // Runs rows grouped by adapter (nullptr = the base module): features [n][F] raw, one instruction per
  // row (tokenised with Tokenize). Returns n * K * 7 values, de-normalised and clipped to [-1, 1].
  // INTERNAL when the module throws or returns a wrong shape.
  absl::StatusOr<std::vector<float>> Run(const std::vector<std::vector<float>>& features,
                                         const std::vector<std::string>& instructions,
                                         const std::vector<const TorchScriptAdapter*>& adapters) const;

 private:
  struct Impl;
  TorchScriptModel(TorchScriptConfig spec, std::unique_ptr<Impl> impl);
  TorchScriptConfig spec_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::policy::internal
