// flare-policy: serves PolicyService (proto/flare/v1/policy.proto), the standard gRPC health service
// and server reflection, and Prometheus metrics at http://<host>:<metrics_port>/metrics.
// Optionally over TLS and with a bearer token (services/common/server_flags.h).
// SIGTERM or SIGINT shuts it down gracefully: in-flight calls get --shutdown_grace_s to finish.
#include <iostream>
#include <memory>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "core/common/paths.h"
#include "core/policy/policy.h"
#include "services/common/metrics.h"
#include "services/common/server_flags.h"
#include "services/policy/policy_service.h"

// Observations are low-dimensional vectors; the limit bounds abuse.
FLARE_SERVER_FLAGS(/*port=*/50052, /*metrics_port=*/9102, /*max_message_bytes=*/int64_t{16} << 20);
ABSL_FLAG(std::string, model, "", "Backbone directory (policy_config.json, model.safetensors); empty: <root>/models/vla_lowdim.");
ABSL_FLAG(std::string, adapter_root, "", "Directory adapters are loaded from; empty: <model>/adapters.");
ABSL_FLAG(bool, load_all_adapters, true, "Load every adapter under the adapter root at start.");
ABSL_FLAG(int, max_batch, 16, "Most requests per forward pass.");
ABSL_FLAG(double, max_batch_delay_ms, 0.0, "Longest a request waits for others to join its batch.");
ABSL_FLAG(int, threads, 1, "libtorch intra-op threads.");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-policy: " << message << "\n";
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-policy: the FLARE policy backbone and its LoRA adapters as a gRPC service.");
  absl::ParseCommandLine(argc, argv);
  absl::StatusOr<flare::services::ServerOptions> server_options = flare::services::ServerOptionsFromFlags("flare-policy");
  if (!server_options.ok()) return Fail(server_options.status().ToString());
  if (absl::GetFlag(FLAGS_max_batch) < 1) return Fail("--max_batch must be at least 1");
  if (!(absl::GetFlag(FLAGS_max_batch_delay_ms) >= 0)) return Fail("--max_batch_delay_ms must be >= 0");

  absl::StatusOr<flare::services::ShutdownSignals> signals = flare::services::ShutdownSignals::Block();
  if (!signals.ok()) return Fail(signals.status().ToString());

  std::string model = absl::GetFlag(FLAGS_model);
  if (model.empty()) model = flare::ProjectRoot() + "/models/vla_lowdim";
  flare::policy::PolicyOptions po;
  po.adapter_root = absl::GetFlag(FLAGS_adapter_root);
  po.load_all_adapters = absl::GetFlag(FLAGS_load_all_adapters);
  po.num_threads = absl::GetFlag(FLAGS_threads);
  auto policy = flare::policy::Policy::Load(model, po);
  if (!policy.ok()) return Fail(policy.status().ToString());

  flare::metrics::Registry registry;
  flare::policy::BatcherOptions bo;
  bo.max_batch = absl::GetFlag(FLAGS_max_batch);
  bo.max_delay = absl::Microseconds(static_cast<int64_t>(absl::GetFlag(FLAGS_max_batch_delay_ms) * 1000));
  auto service = flare::services::PolicyServiceImpl::Create(policy->get(), bo, registry);
  if (!service.ok()) return Fail(service.status().ToString());
  auto server = flare::services::GrpcServer::Start(*server_options, {service->get()}, &registry);
  if (!server.ok()) return Fail(server.status().ToString());
  std::cerr << "flare-policy: " << (*policy)->ListAdapters().size() << " adapters from " << (*policy)->adapter_root()
            << "; " << (*server)->Describe() << "\n";

  std::cerr << "flare-policy: " << signals->Wait() << ", shutting down\n";
  (*server)->Shutdown();
  std::cerr << "flare-policy: stopped\n";
  return 0;
}
