// Batches concurrent inference requests from many sessions into one forward pass, whatever adapter
// each names (Policy::InferBatch runs mixed adapters per row). A batch closes when it holds
// max_batch requests or when its oldest request has waited max_delay, whichever comes first, so the
// delay a request can pick up from batching is bounded.
#pragma once

#include <functional>
#include <memory>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "core/policy/policy.h"

namespace flare::policy {

struct BatcherOptions {
  int max_batch = 16;
  absl::Duration max_delay = absl::Microseconds(500);
};

class Batcher {
 public:
  // `policy` must outlive the batcher. One worker thread runs the batches.
  Batcher(Policy* policy, const BatcherOptions& options);
  ~Batcher();  // finishes queued requests, then stops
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
