#include "core/policy/batcher.h"

#include <deque>
#include <thread>

#include "absl/synchronization/mutex.h"

namespace flare::policy {

struct Batcher::Impl {
  struct Pending {
    InferRequest request;
    absl::Time enqueued;
    bool done = false;
    absl::StatusOr<InferResult> result = absl::UnknownError("not run");
  };

  Policy* policy;
  BatcherOptions options;
  absl::Mutex mu;
  std::deque<Pending*> queue ABSL_GUARDED_BY(mu);
  bool stopping ABSL_GUARDED_BY(mu) = false;
  std::function<void(int, double)> observer;
  std::thread worker;

  void Run() {
    while (true) {
      std::vector<Pending*> batch;
      {
        absl::MutexLock l(&mu);
        auto has_work = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return stopping || !queue.empty(); };
        mu.Await(absl::Condition(&has_work));
        if (queue.empty() && stopping) return;
        // Wait for more requests until the batch is full or the oldest has waited max_delay.
        const absl::Time deadline = queue.front()->enqueued + options.max_delay;
        auto full = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
          return stopping || static_cast<int>(queue.size()) >= options.max_batch;
        };
        mu.AwaitWithDeadline(absl::Condition(&full), deadline);
        while (!queue.empty() && static_cast<int>(batch.size()) < options.max_batch) {
          batch.push_back(queue.front());
          queue.pop_front();
        }
      }
      std::vector<InferRequest> requests;
      requests.reserve(batch.size());
      for (Pending* p : batch) requests.push_back(std::move(p->request));
      auto results = policy->InferBatch(requests);
      if (observer) {
        double dt = 0;
        for (const auto& r : results) if (r.ok()) dt = r->inference_s;
        observer(static_cast<int>(batch.size()), dt);
      }
      absl::MutexLock l(&mu);
      for (size_t i = 0; i < batch.size(); ++i) {
        batch[i]->result = std::move(results[i]);
        batch[i]->done = true;
      }
    }
  }
};

Batcher::Batcher(Policy* policy, const BatcherOptions& options) : impl_(std::make_unique<Impl>()) {
  impl_->policy = policy;
  impl_->options = options;
  if (impl_->options.max_batch < 1) impl_->options.max_batch = 1;
  impl_->worker = std::thread([this] { impl_->Run(); });
}

Batcher::~Batcher() {
  {
    absl::MutexLock l(&impl_->mu);
    impl_->stopping = true;
  }
  impl_->worker.join();
}

void Batcher::SetBatchObserver(std::function<void(int, double)> observer) { impl_->observer = std::move(observer); }

absl::StatusOr<InferResult> Batcher::Infer(InferRequest request) {
  Impl::Pending p;
  p.request = std::move(request);
  absl::MutexLock l(&impl_->mu);
  p.enqueued = absl::Now();
  impl_->queue.push_back(&p);
  impl_->mu.Await(absl::Condition(&p.done));
  return std::move(p.result);
}

}  // namespace flare::policy
