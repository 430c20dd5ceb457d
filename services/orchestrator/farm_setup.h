// Builds an evaluation (spec and links) from user-level options, shared by `flare eval` and by
// flare-orchestrator's RunEvaluation RPC. Services given by address are reached over gRPC; a
// service left out runs in-process (the simulator core, the policy runtime from a model directory,
// the oracle arbiter).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/orchestrator/eval_farm.h"
#include "services/common/security.h"

namespace flare::orch {

struct FarmOptions {
  std::vector<std::string> sim_addresses;  // empty: in-process simulators
  std::string policy_address;              // empty: in-process policy from model_dir
  std::string arbiter_address;             // empty: the in-process oracle (method oracle only)
  std::string arbiter_backend;             // the backend method `flare` asks for ("" = arbiter default)
  std::string model_dir;                   // in-process policy: backbone + adapters/ (default models/vla_lowdim)
  std::string config_dir;                  // task configs
  services::ClientSecurity security;       // TLS and bearer token for the services given by address
};

// The links, and the adapter ids the policy holds (for choosing each method's adapters).
struct FarmSetup {
  FarmLinks links;
  std::vector<std::string> adapter_ids;
  std::string description;  // e.g. "sim: 2 replicas over gRPC; policy: in-process; monitor: oracle (in-process)"
};

absl::StatusOr<FarmSetup> MakeFarm(const FarmOptions& options);

// Each method's adapters for `task`, by the naming convention of the shipped models:
//   base, reset_only, oracle_reset_only -> <task>_base (or <task>_noperturb); retry, flare, oracle ->
//   <task>_retry (or <task>);
//   reset skills (monitored methods) -> every <task>_reset_<object>; a <family>_d1 task also takes
//   <family>_d0_reset_<object> for each object it has no skill of its own for.
// INVALID_ARGUMENT naming the missing adapter.
absl::StatusOr<MethodAdapters> AdaptersFor(const std::string& task_id, Method method,
                                           const std::vector<std::string>& adapter_ids);

}  // namespace flare::orch
