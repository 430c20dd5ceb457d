// In-process links over the real runtimes: the policy (libtorch, core/policy) and the oracle
// arbiter (core/arbiter). With InProcessSim they give the in-process baseline of a closed-loop
// episode, against which the gRPC orchestrator's overhead is measured. Kept apart from the core
// orchestrator library so that it does not pull libtorch in.
#pragma once

#include <memory>
#include <string>

#include "core/orchestrator/links.h"

namespace flare::policy {
class Policy;
}
namespace flare::arbiter {
class TaskCatalog;
}

namespace flare::orch {

// Runs every query on a shared in-process Policy (thread-safe).
class LocalPolicy : public PolicyLink {
 public:
  explicit LocalPolicy(std::shared_ptr<policy::Policy> policy);
  absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery& query) override;

 private:
  std::shared_ptr<policy::Policy> policy_;
};

// The oracle monitor: decides from the frame's OOD predicates (privileged simulator state). Its
// results are the paper's "Ours-Oracle" upper bound, never an MLLM's.
class OracleMonitor : public MonitorLink {
 public:
  explicit OracleMonitor(std::shared_ptr<const arbiter::TaskCatalog> catalog);
  absl::StatusOr<MonitorVerdict> Judge(const MonitorQuery& query) override;
  bool NeedsImages() const override { return false; }
  std::string BackendName() const override { return "oracle"; }

 private:
  std::shared_ptr<const arbiter::TaskCatalog> catalog_;
};

}  // namespace flare::orch
