// Batches concurrent inference requests from many sessions into one forward pass, whatever adapter
// each names (Policy::InferBatch runs mixed adapters per row). Requests that arrive while a forward
// pass runs are batched into the next one (up to max_batch); the calling threads run the passes
// themselves (leader/follower), so a request waits at most for the pass in progress, plus max_delay
// when that is set (an extra wait for a fuller batch; 0, the default, adds none).
#pragma once

#include <functional>
#include <memory>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "core/policy/policy.h"

namespace flare::policy {

struct BatcherOptions {
  int max_batch = 16;
  absl::Duration max_delay = absl::ZeroDuration();
};

class Batcher {
 public:
  // `policy` must outlive the batcher.
  Batcher(Policy* policy, const BatcherOptions& options);
  ~Batcher();  // waits for passes in progress
  Batcher(const Batcher&) = delete;
  Batcher& operator=(const Batcher&) = delete;

  // Blocks until the request's batch has run; the result's batch_size says how many shared it.
  absl::StatusOr<InferResult> Infer(InferRequest request);
  // Called once per batch with its size and forward time (for metrics); set before the first Infer.
  void SetBatchObserver(std::function<void(int batch_size, double seconds)> observer);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::policy
