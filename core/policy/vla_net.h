// Internal to core/policy (includes libtorch: only the few translation units that run the network
// include it). The compact vision-language-action network in low_dim mode and LoRA on its linears.
//
//   features [B, F] --obs_enc (2 linears)--> [B, H]
//   tokens [B, T] --embedding + positions + transformer layers + masked mean + lang.out--> [B, H]
//   concat [B, 2H] --trunk.fc0, trunk.fc1 (residual)--> [B, H] --head.fc0, head.out--> [B, K * 7]
// With the flow head, trunk.fc0 also takes the noisy chunk x_t [B, K * 7] and the embedding of the
// flow time t [B, 32], and head.out gives the velocity dx/dt; the observation and instruction
// encodings are computed once per inference and the trunk and head run flow_steps times.
// Parameters live in a name -> tensor map whose names are the PEFT module paths plus ".weight"/".bias".
#pragma once

#include <torch/torch.h>

#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "core/policy/adapter.h"
#include "core/policy/features.h"
#include "core/policy/safetensors.h"

namespace flare::policy::internal {

struct LoraWeights {
  torch::Tensor A;  // [r, in]
  torch::Tensor B;  // [out, r]
};

struct TorchAdapter {
  int r = 0;
  double scaling = 1.0;
  double dropout = 0.0;  // applied to the LoRA branch's input while training
  std::map<std::string, LoraWeights> modules;
  int64_t MemoryBytes() const;
};

// Which rows of a batch run with which adapter; an undefined `rows` means every row.
struct AdapterRows {
  const TorchAdapter* adapter = nullptr;
  torch::Tensor rows;  // int64 row indices
};

// y = x W^T + b + sum over groups of scaling * B (A x) on that group's rows (the unmerged path, which
// lets one batch mix adapters).
torch::Tensor LoraLinear(const torch::Tensor& x, const torch::Tensor& W, const torch::Tensor& b,
                         const std::string& module, const std::vector<AdapterRows>& adapters, bool training);

class VlaNet {
 public:
  // Random initialisation from libtorch's global generator (seed it with torch::manual_seed).
  explicit VlaNet(const ModelConfig& config);

  const ModelConfig& config() const { return config_; }
  ModelConfig& mutable_config() { return config_; }
  std::map<std::string, torch::Tensor>& params() { return params_; }
  std::vector<torch::Tensor> ParameterList() const;
  // Every adaptable linear layer: module path -> {out, in}.
  std::map<std::string, std::pair<int64_t, int64_t>> LoraShapes() const;

  // tokens [B, T] int64 -> [B, H].
  torch::Tensor EncodeInstruction(const torch::Tensor& tokens) const;
  // Normalised features [B, F] and instruction embeddings [B, H] -> normalised action chunk [B, K * 7].
  torch::Tensor Forward(const torch::Tensor& features_n, const torch::Tensor& lang,
                        const std::vector<AdapterRows>& adapters, bool training) const;
  // rgb mode: also the cameras' images [B, C, 3, S, S] float in [0, 1] (ImagesToTensor), whose
  // encodings join the proprio features before obs_enc.fc0. Undefined images: low_dim mode.
  torch::Tensor Forward(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                        const std::vector<AdapterRows>& adapters, bool training) const;
  // The flow head's initial chunk is `noise` [B, K * 7] (standard normal; Policy seeds it from the
  // request so an observation always gives the same chunk). Ignored by the regression head.
  torch::Tensor Forward(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                        const std::vector<AdapterRows>& adapters, bool training, const torch::Tensor& noise) const;
  // The training loss on normalised targets [B, K * 7] weighted per element by `weight` (0 = not a
  // target): the mean absolute error of the chunk (regression), or the mean squared error of the
  // predicted velocity at a random time and noise from libtorch's global generator (flow).
  torch::Tensor Loss(const torch::Tensor& features_n, const torch::Tensor& images, const torch::Tensor& lang,
                     const torch::Tensor& target_n, const torch::Tensor& weight,
                     const std::vector<AdapterRows>& adapters, bool training) const;
  // Per camera c: rgb.<c>.conv0 (3 -> 16, 5x5, stride 2), conv1 (16 -> 32, 3x3, stride 2), conv2
  // (32 -> 32, 3x3), ReLU, a spatial softmax (32 expected (x, y) keypoints), rgb.<c>.fc (64 -> 64),
  // GELU: [B, C, 3, S, S] -> [B, 64 C].
  torch::Tensor EncodeImages(const torch::Tensor& images) const;
  static constexpr int kImageFeaturesPerCamera = 64;

  // Folds an adapter into copies of the adapted weights (the base weights stay untouched, so Unmerge
  // is exact). While merged, a batch whose only group is that adapter over all rows uses the merged
  // copies and skips the LoRA branch; any other batch takes the unmerged path.
  void Merge(const TorchAdapter* adapter);
  void Unmerge();
  const TorchAdapter* merged() const { return merged_; }

  SafetensorsFile ToSafetensors() const;
  // INVALID_ARGUMENT naming a missing, extra or mis-shaped tensor.
  absl::Status FromSafetensors(const SafetensorsFile& file);

 private:
  torch::Tensor Linear(const std::string& module, const torch::Tensor& x, const std::vector<AdapterRows>& adapters,
                       bool training) const;
  // obs_enc over the features (and images): [B, H].
  torch::Tensor EncodeObservation(const torch::Tensor& features_n, const torch::Tensor& images, bool training) const;
  // trunk and head on the encodings; `flow_in` [B, K * 7 + 32] (noisy chunk, time) for the flow head.
  torch::Tensor Decode(const torch::Tensor& obs, const torch::Tensor& lang, const torch::Tensor& flow_in,
                       const std::vector<AdapterRows>& adapters, bool training) const;
  void AddLinear(const std::string& module, int64_t in, int64_t out);
  void AddConv(const std::string& module, int64_t in, int64_t out, int64_t kernel);
  void AddLayerNorm(const std::string& module, int64_t dim);

  ModelConfig config_;
  std::map<std::string, torch::Tensor> params_;
  const TorchAdapter* merged_ = nullptr;
  std::map<std::string, torch::Tensor> merged_weights_;
};

// Conversions between the file-level adapter and tensors. FromLoraAdapter checks shapes against the net.
absl::StatusOr<TorchAdapter> FromLoraAdapter(const LoraAdapter& adapter, const VlaNet& net);
LoraAdapter ToLoraAdapter(const TorchAdapter& adapter, const LoraConfig& config);
// A fresh trainable adapter on `targets`: A Kaiming-uniform (as PEFT), B zero, both requiring grad.
TorchAdapter NewTrainableAdapter(const VlaNet& net, const std::vector<std::string>& targets, int r, double alpha,
                                 double dropout);

// `rows` samples of config.cameras images, stored [rows, C, S, S, 3] uint8 (AppendCameraImages'
// layout) -> [rows, C, 3, S, S] float in [0, 1].
torch::Tensor ImagesToTensor(const uint8_t* pixels, int64_t rows, const ModelConfig& config);

// The flow time's sinusoidal embedding: t [B, 1] in [0, 1] -> [B, 32] (sin and cos of 16 frequencies).
torch::Tensor FlowTimeEmbedding(const torch::Tensor& t);

// Tensor <-> RawTensor (float32).
RawTensor ToRaw(const torch::Tensor& t);
absl::StatusOr<torch::Tensor> FromRaw(const RawTensor& raw);

}  // namespace flare::policy::internal
