// Prometheus metrics of the orchestrator (names and labels per ARCHITECTURE.md): episodes by task,
// method and outcome; success rate by task and method; resets by task and object; adapter swaps;
// control step, policy, sim and monitor latency; episodes in flight; infrastructure retries.
#pragma once

#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "core/orchestrator/eval_farm.h"
#include "services/common/metrics.h"

namespace flare::orch {

class OrchestratorMetrics {
 public:
  static absl::StatusOr<std::unique_ptr<OrchestratorMetrics>> Create(metrics::Registry& registry);
  // Installs the farm observers that feed these metrics.
  void Attach(FarmLinks& links);

 private:
  OrchestratorMetrics() = default;
  void OnEpisode(const EpisodeRow& row, const EpisodeOutcome* outcome);

  std::mutex mu_;
  std::map<std::pair<std::string, std::string>, std::pair<int, int>> counts_;  // (task, method) -> (succ, n)
  std::unique_ptr<metrics::CounterFamily> episodes_, resets_, swaps_, retries_;
  std::unique_ptr<metrics::GaugeFamily> success_rate_;
  metrics::Gauge in_flight_;
  std::unique_ptr<metrics::HistogramFamily> latency_;
  metrics::Histogram control_, policy_, sim_, monitor_;
};

}  // namespace flare::orch
