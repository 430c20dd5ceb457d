#include "services/orchestrator/orch_metrics.h"

#include <nlohmann/json.hpp>

namespace flare::orch {

absl::StatusOr<std::unique_ptr<OrchestratorMetrics>> OrchestratorMetrics::Create(metrics::Registry& r) {
  std::unique_ptr<OrchestratorMetrics> m(new OrchestratorMetrics());
  auto episodes = r.AddCounterFamily("flare_orchestrator_episodes_total", "Episodes finished, by task, method and outcome.");
  auto resets = r.AddCounterFamily("flare_orchestrator_resets_total", "Reset skills started, by task and object.");
  auto swaps = r.AddCounterFamily("flare_orchestrator_adapter_swaps_total", "Adapter swaps, by task and method.");
  auto retries = r.AddCounterFamily("flare_orchestrator_infra_retries_total",
                                    "Episodes retried after an infrastructure fault, by task and method.");
  auto rate = r.AddGaugeFamily("flare_orchestrator_success_rate", "Success rate of the running evaluation, by task and method.");
  auto inflight = r.AddGaugeFamily("flare_orchestrator_episodes_in_flight", "Episodes running now.");
  auto latency = r.AddHistogramFamily("flare_orchestrator_latency_seconds",
                                      "Latency of one control step and of the calls in it, by component.",
                                      {0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5});
  for (const absl::Status& s : {episodes.status(), resets.status(), swaps.status(), retries.status(), rate.status(),
                                inflight.status(), latency.status()}) {
    if (!s.ok()) return s;
  }
  m->episodes_ = std::make_unique<metrics::CounterFamily>(*episodes);
  m->resets_ = std::make_unique<metrics::CounterFamily>(*resets);
  m->swaps_ = std::make_unique<metrics::CounterFamily>(*swaps);
  m->retries_ = std::make_unique<metrics::CounterFamily>(*retries);
  m->success_rate_ = std::make_unique<metrics::GaugeFamily>(*rate);
  m->latency_ = std::make_unique<metrics::HistogramFamily>(*latency);
  m->in_flight_ = *inflight->WithLabels({});
  m->control_ = *latency->WithLabels({{"component", "control_step"}});
  m->policy_ = *latency->WithLabels({{"component", "policy"}});
  m->sim_ = *latency->WithLabels({{"component", "sim"}});
  m->monitor_ = *latency->WithLabels({{"component", "monitor"}});
  return m;
}

void OrchestratorMetrics::Attach(FarmLinks& links) {
  links.on_episode = [this](const EpisodeRow& row, const EpisodeOutcome* out) { OnEpisode(row, out); };
  links.on_infra_retry = [this](const std::string& task, const std::string& method) {
    if (auto c = retries_->WithLabels({{"task", task}, {"method", method}}); c.ok()) c->Increment();
  };
  links.on_in_flight = [this](int delta) { in_flight_.Increment(delta); };
}

void OrchestratorMetrics::OnEpisode(const EpisodeRow& row, const EpisodeOutcome* out) {
  if (auto c = episodes_->WithLabels({{"task", row.task_id}, {"method", row.method}, {"outcome", row.outcome}});
      c.ok()) {
    c->Increment();
  }
  if (out == nullptr) return;
  {
    std::lock_guard<std::mutex> l(mu_);
    auto& [succ, n] = counts_[{row.task_id, row.method}];
    succ += out->success;
    ++n;
    if (auto g = success_rate_->WithLabels({{"task", row.task_id}, {"method", row.method}}); g.ok()) {
      g->Set(static_cast<double>(succ) / n);
    }
  }
  for (const FsmEvent& e : out->events) {
    if (e.trigger != Trigger::kOodConfirmed) continue;
    if (auto c = resets_->WithLabels({{"task", row.task_id}, {"object", e.object}}); c.ok()) c->Increment();
  }
  if (out->adapter_swaps > 0) {
    if (auto c = swaps_->WithLabels({{"task", row.task_id}, {"method", row.method}}); c.ok()) {
      c->Increment(out->adapter_swaps);
    }
  }
  for (double ms : out->control_step_ms) control_.Observe(ms / 1e3);
  for (double ms : out->policy_ms) policy_.Observe(ms / 1e3);
  for (double ms : out->sim_ms) sim_.Observe(ms / 1e3);
  for (double ms : out->monitor_ms) monitor_.Observe(ms / 1e3);
}

}  // namespace flare::orch
