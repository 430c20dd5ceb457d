// flare-sim: serves SimService (proto/flare/v1/sim.proto), the standard gRPC health service and
// server reflection, and Prometheus metrics at http://<host>:<metrics_port>/metrics; optionally over
// TLS and with a bearer token (services/common/server_flags.h). SIGTERM or SIGINT shuts it down
// gracefully: in-flight calls get --shutdown_grace_s to finish.
#include <iostream>
#include <memory>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "services/common/metrics.h"
#include "services/common/server_flags.h"
#include "services/sim/sim_service.h"

// States and actions are small; the limit bounds abuse.
FLARE_SERVER_FLAGS(/*port=*/50051, /*metrics_port=*/9101, /*max_message_bytes=*/int64_t{16} << 20);
ABSL_FLAG(int, max_sessions, 64, "Most sessions open at once; CreateSession beyond it is RESOURCE_EXHAUSTED.");
ABSL_FLAG(std::string, config_dir, "",
          "Task config directory; empty means $FLARE_CONFIG_DIR, else the source tree's configs/tasks.");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-sim: " << message << "\n";
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-sim: the FLARE MuJoCo task suite as a gRPC service.");
  absl::ParseCommandLine(argc, argv);
  absl::StatusOr<flare::services::ServerOptions> server_options = flare::services::ServerOptionsFromFlags("flare-sim");
  if (!server_options.ok()) return Fail(server_options.status().ToString());
  absl::StatusOr<flare::services::ShutdownSignals> signals = flare::services::ShutdownSignals::Block();
  if (!signals.ok()) return Fail(signals.status().ToString());

  flare::metrics::Registry registry;
  flare::services::SimServiceOptions options;
  options.config_dir = absl::GetFlag(FLAGS_config_dir);
  options.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  absl::StatusOr<std::unique_ptr<flare::services::SimServiceImpl>> service =
      flare::services::SimServiceImpl::Create(options, registry);
  if (!service.ok()) return Fail(service.status().ToString());

  auto server = flare::services::GrpcServer::Start(*server_options, {service->get()}, &registry);
  if (!server.ok()) return Fail(server.status().ToString());
  std::cerr << "flare-sim: " << (*server)->Describe() << "\n";

  std::cerr << "flare-sim: " << signals->Wait() << ", shutting down\n";
  (*server)->Shutdown();
  std::cerr << "flare-sim: stopped\n";
  return 0;
}
