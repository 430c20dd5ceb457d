#include "core/policy/batcher.h"

#include <deque>

#include "absl/synchronization/mutex.h"

namespace flare::policy {

// Leader/follower batching with no dedicated thread: a request that finds no forward pass running
// becomes the leader and runs one for everything queued (itself included, up to max_batch); requests
// that arrive while a pass runs queue up and go together in the next one. A request therefore waits
// at most for the pass in progress plus its own (and max_delay when that is set), and a lone request
// on an idle server runs at once, without handing over between threads.
struct Batcher::Impl {
  struct Pending {
    InferRequest request;
    bool done = false;
    absl::StatusOr<InferResult> result = absl::UnknownError("not run");
  };

  Policy* policy;
  BatcherOptions options;
  absl::Mutex mu;
  std::deque<Pending*> queue ABSL_GUARDED_BY(mu);
  bool running ABSL_GUARDED_BY(mu) = false;
  std::function<void(int, double)> observer;
};

Batcher::Batcher(Policy* policy, const BatcherOptions& options) : impl_(std::make_unique<Impl>()) {
  impl_->policy = policy;
  impl_->options = options;
  if (impl_->options.max_batch < 1) impl_->options.max_batch = 1;
}

Batcher::~Batcher() {
  // Every Infer call has returned by the time its caller can destroy the batcher.
  absl::MutexLock l(&impl_->mu);
  auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(impl_->mu) { return !impl_->running && impl_->queue.empty(); };
  impl_->mu.Await(absl::Condition(&idle));
}

void Batcher::SetBatchObserver(std::function<void(int, double)> observer) { impl_->observer = std::move(observer); }

absl::StatusOr<InferResult> Batcher::Infer(InferRequest request) {
  Impl& im = *impl_;
  Impl::Pending p;
  p.request = std::move(request);
  absl::MutexLock l(&im.mu);
  im.queue.push_back(&p);
  auto done_or_idle = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(im.mu) { return p.done || !im.running; };
  while (!p.done) {
    im.mu.Await(absl::Condition(&done_or_idle));
    if (p.done) break;
    // Lead the next pass.
    im.running = true;
    if (im.options.max_delay > absl::ZeroDuration() && static_cast<int>(im.queue.size()) < im.options.max_batch) {
      auto full = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(im.mu) {
        return static_cast<int>(im.queue.size()) >= im.options.max_batch;
      };
      im.mu.AwaitWithTimeout(absl::Condition(&full), im.options.max_delay);
    }
    std::vector<Impl::Pending*> batch;
    while (!im.queue.empty() && static_cast<int>(batch.size()) < im.options.max_batch) {
      batch.push_back(im.queue.front());
      im.queue.pop_front();
    }
    std::vector<InferRequest> requests;
    requests.reserve(batch.size());
    for (Impl::Pending* q : batch) requests.push_back(std::move(q->request));
    im.mu.Unlock();
    auto results = im.policy->InferBatch(requests);
    if (im.observer) {
      double dt = 0;
      for (const auto& r : results)
        if (r.ok()) dt = r->inference_s;
      im.observer(static_cast<int>(batch.size()), dt);
    }
    im.mu.Lock();
    for (size_t i = 0; i < batch.size(); ++i) {
      batch[i]->result = std::move(results[i]);
      batch[i]->done = true;
    }
    im.running = false;
  }
  return std::move(p.result);
}

}  // namespace flare::policy
