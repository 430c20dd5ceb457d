// `flare train`: behaviour cloning of the VLA backbone on every task's data, or of one LoRA adapter on
// one skill's data with the backbone frozen. Adam at a constant learning rate, the dataset's training
// mask respected (a step with train_mask 0, e.g. a perturbation step, is never a target, neither as the
// first action of a chunk nor inside one; past a demo's end a chunk repeats its last action), a
// validation split, periodic checkpoints with exact resume,
// and determinism for a seed (batches and dropout are drawn from generators keyed by (seed, step)).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/policy/features.h"

namespace flare::policy {

struct TrainOptions {
  std::vector<std::string> data_paths;  // robomimic HDF5 files (FLARE's task_id attribute names the task)
  std::string out_dir;                  // backbone: model dir; adapter: the PEFT adapter dir
  std::string backbone_dir;             // empty: train a backbone; else train an adapter on it
  // Backbone mode only: start from this backbone's weights, configuration and normalisation
  // (every weight trained; `model` is ignored) rather than from a fresh network: a fine-tune of
  // the whole backbone on new data. Empty: a fresh backbone.
  std::string init_dir;
  std::string adapter_name;             // recorded in the log; required with backbone_dir
  std::string instruction;              // overrides the task's instruction (e.g. a reset skill's)
  std::string reset_object;             // adapter metadata for a reset skill
  int rank = 16;
  double alpha = 32;
  double lora_dropout = 0.05;
  int steps = 20000;
  int batch_size = 256;
  double lr = 2.5e-4;  // the paper's constant rate
  // "constant" (the paper's) or "cosine": lr * 0.5 * (1 + cos(pi * step / steps)), a decay to zero
  // that a small network trained from scratch converges further with (docs/policy.md).
  std::string lr_schedule = "constant";
  uint64_t seed = 0;
  int num_threads = 1;
  // Steps; the checkpoint lives in <out_dir>/checkpoint and holds that step's weights in loadable
  // form. <out_dir> gets the weights (with training_log.json) only when the run finishes.
  int checkpoint_every = 2000;
  int eval_every = 1000;        // validation loss every this many steps
  bool resume = true;           // continue from <out_dir>/checkpoint when present
  int max_demos = 0;            // per file; 0 = all
  // Adapter mode: normalise the actions with this data's own statistics (stored in the adapter)
  // rather than the backbone's; for skills whose motions the backbone's data never held.
  bool own_action_norm = false;
  ModelConfig model;            // architecture of a new backbone (normalisation is computed)
  // Called after every step: step (1-based), total, training loss, latest validation loss (NaN before the first).
  std::function<void(int, int, double, double)> on_step;
};

struct TrainReport {
  int steps = 0;
  int resumed_from = 0;
  int64_t train_samples = 0, valid_samples = 0;
  int train_demos = 0, valid_demos = 0;
  // Training loss, mean of the whole run's first / last 100 steps (a resumed run's too, from its
  // checkpoint; NaN where the checkpoint predates that and no step was run).
  double first_loss = 0, final_loss = 0;
  double valid_loss = 0;                  // at the end
  double seconds = 0;
  int64_t trainable_parameters = 0;
};

// Errors: INVALID_ARGUMENT for bad options or data (no files, a file without a task id and no
// instruction, no training targets); the reader's and the model loader's errors as they are.
absl::StatusOr<TrainReport> Train(const TrainOptions& options);

}  // namespace flare::policy
