// The in-process policy runtime: one backbone in memory and a registry of LoRA adapters, with
// batched inference where every request names its adapter (rows of one batch may use different
// adapters: the unmerged LoRA path). Used by `flare rollout`, by flare-policy's gRPC service and by
// the orchestrator's in-process baseline. libtorch stays behind the pointer to implementation.
//
// Thread safety: every method may be called from any thread. Inference holds shared references to
// the adapters it runs with, so LoadAdapter / UnloadAdapter never disturb requests in flight.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/policy/features.h"
#include "core/sim/types.h"

namespace flare::policy {

// The adapter id that names the bare backbone (no LoRA).
inline constexpr char kBaseAdapterId[] = "base";

using Action7 = std::array<double, 7>;
using ActionChunk = std::vector<Action7>;

struct AdapterInfo {
  std::string adapter_id;
  std::string path;  // canonical directory it was loaded from
  int rank = 0;
  double alpha = 0;
  std::vector<std::string> target_modules;
  std::string task_id;
  std::string reset_object;
  std::string instruction;
  int64_t parameter_count = 0;
  int64_t memory_bytes = 0;
  double load_s = 0;  // time to read and check it
};

struct InferRequest {
  std::string adapter_id;  // required; kBaseAdapterId for the bare backbone
  // robomimic low_dim keys (see LowDimFeatures): robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object.
  std::map<std::string, std::vector<double>> low_dim;
  // Language conditioning; empty uses the adapter's own instruction (its metadata).
  std::string instruction;
  // rgb models: one image per config().cameras entry, image_size x image_size (ignored otherwise).
  std::map<std::string, sim::Image> images;
};

struct InferResult {
  ActionChunk chunk;       // config().chunk actions, each clipped to [-1, 1]
  int batch_size = 1;      // requests that shared the forward pass
  double inference_s = 0;  // time of that forward pass
};

struct PolicyOptions {
  // Where LoadAdapter may read from; empty means <model_dir>/adapters. Paths outside it are refused.
  std::string adapter_root;
  bool load_all_adapters = true;  // load every adapter directory under the root at start
  int num_threads = 1;            // libtorch intra-op threads (process-wide setting)
};

class Policy {
 public:
  // Reads <model_dir>/policy_config.json and model.safetensors. NOT_FOUND when either is missing;
  // INVALID_ARGUMENT for a malformed config or weights that do not fit it. A config with "format":
  // "torchscript" loads <model_dir>/model.pt instead (a user's own module; see torchscript_model.h):
  // INVALID_ARGUMENT for a file that is no TorchScript archive or whose forward has another signature.
  // Its adapters are merged into a per-adapter copy of the module, so Merge/Unmerge do nothing there.
  static absl::StatusOr<std::unique_ptr<Policy>> Load(const std::string& model_dir, const PolicyOptions& options = {});
  ~Policy();
  Policy(const Policy&) = delete;
  Policy& operator=(const Policy&) = delete;

  // Loads a PEFT adapter directory (absolute, or relative to the adapter root) under `adapter_id`.
  // Errors (the registry is unchanged on every error): INVALID_ARGUMENT for an empty or reserved id or a
  // malformed adapter; PERMISSION_DENIED for a path outside the adapter root; NOT_FOUND for a missing
  // path; ALREADY_EXISTS when the id is loaded and !replace; FAILED_PRECONDITION when the adapter's
  // modules or shapes do not fit the backbone.
  absl::StatusOr<AdapterInfo> LoadAdapter(const std::string& adapter_id, const std::string& path, bool replace = false);
  // NOT_FOUND for an id that is not loaded (or "base"). Requests already running with it finish.
  absl::Status UnloadAdapter(const std::string& adapter_id);
  std::vector<AdapterInfo> ListAdapters() const;  // sorted by id
  absl::StatusOr<AdapterInfo> GetAdapter(const std::string& adapter_id) const;

  // One forward pass for all requests. Each row's status is separate: INVALID_ARGUMENT for a missing
  // key, a wrong size or a non-finite value (and, for an rgb model, a missing camera image or one of
  // another size); NOT_FOUND for an unknown adapter. Valid rows still run.
  std::vector<absl::StatusOr<InferResult>> InferBatch(const std::vector<InferRequest>& requests);
  absl::StatusOr<InferResult> Infer(const InferRequest& request);

  // Folds one adapter into the weights, for a deployment that serves a single skill: requests for it
  // alone then skip the LoRA branch; others still run (unmerged). NOT_FOUND for an unknown id.
  absl::Status Merge(const std::string& adapter_id);
  void Unmerge();

  // For a TorchScript model (policy_config.json "format": "torchscript", docs/policy.md) chunk,
  // action_dim, max_objects, vocab_size and max_tokens are its own and head is "torchscript".
  const ModelConfig& config() const;
  // The low_dim keys every request must carry.
  std::vector<std::string> RequiredLowDimKeys() const;
  bool is_torchscript() const;
  const std::string& adapter_root() const;
  // Instruction strings are encoded once and cached; this many are cached now.
  int CachedInstructions() const;

 private:
  struct Impl;
  explicit Policy(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::policy
