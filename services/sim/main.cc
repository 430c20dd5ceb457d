// flare-sim: serves SimService (proto/flare/v1/sim.proto), the standard gRPC health service and
// server reflection, and Prometheus metrics at http://<host>:<metrics_port>/metrics.
// SIGTERM or SIGINT shuts it down gracefully: in-flight calls get --shutdown_grace_s to finish.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <pthread.h>

#include <chrono>
#include <csignal>
#include <cstring>
#include <cstdint>
#include <iostream>
#include <limits>
#include <memory>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "services/common/metrics.h"
#include "services/sim/sim_service.h"

ABSL_FLAG(std::string, host, "0.0.0.0", "Address to bind the gRPC and metrics ports to.");
ABSL_FLAG(int, port, 50051, "gRPC port.");
ABSL_FLAG(int, metrics_port, 9101, "Prometheus metrics port (serves /metrics).");
ABSL_FLAG(int, max_sessions, 64, "Most sessions open at once; CreateSession beyond it is RESOURCE_EXHAUSTED.");
ABSL_FLAG(int64_t, max_message_bytes, int64_t{16} << 20,
          "Largest request message accepted, in bytes (states and actions are small; this bounds abuse).");
ABSL_FLAG(std::string, config_dir, "",
          "Task config directory; empty means $FLARE_CONFIG_DIR, else the source tree's configs/tasks.");
ABSL_FLAG(double, shutdown_grace_s, 5.0, "On SIGTERM/SIGINT, seconds in-flight calls get before cancellation.");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-sim: " << message << "\n";
  return 1;
}

bool ValidPort(int port) { return port >= 0 && port <= 65535; }

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-sim: the FLARE MuJoCo task suite as a gRPC service.");
  absl::ParseCommandLine(argc, argv);

  const std::string host = absl::GetFlag(FLAGS_host);
  const int port = absl::GetFlag(FLAGS_port);
  const int metrics_port = absl::GetFlag(FLAGS_metrics_port);
  const int64_t max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  const double shutdown_grace_s = absl::GetFlag(FLAGS_shutdown_grace_s);
  if (!ValidPort(port)) return Fail(absl::StrCat("--port=", port, " is not a TCP port"));
  if (!ValidPort(metrics_port)) return Fail(absl::StrCat("--metrics_port=", metrics_port, " is not a TCP port"));
  if (max_message_bytes < 1 || max_message_bytes > std::numeric_limits<int>::max()) {
    return Fail(absl::StrCat("--max_message_bytes=", max_message_bytes, " is outside [1, ",
                             std::numeric_limits<int>::max(), "]"));
  }
  if (!(shutdown_grace_s >= 0)) return Fail(absl::StrCat("--shutdown_grace_s=", shutdown_grace_s, " is negative"));

  // Block the shutdown signals before any thread starts, so every thread inherits the mask and
  // only sigwait below receives them (a signal handler may not call Server::Shutdown).
  sigset_t shutdown_signals;
  sigemptyset(&shutdown_signals);
  sigaddset(&shutdown_signals, SIGTERM);
  sigaddset(&shutdown_signals, SIGINT);
  if (pthread_sigmask(SIG_BLOCK, &shutdown_signals, nullptr) != 0) return Fail("cannot block SIGTERM/SIGINT");

  flare::metrics::Registry registry;
  flare::services::SimServiceOptions options;
  options.config_dir = absl::GetFlag(FLAGS_config_dir);
  options.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  absl::StatusOr<std::unique_ptr<flare::services::SimServiceImpl>> service =
      flare::services::SimServiceImpl::Create(options, registry);
  if (!service.ok()) return Fail(service.status().ToString());

  absl::StatusOr<std::unique_ptr<flare::metrics::Exposer>> exposer =
      flare::metrics::Exposer::Start(absl::StrCat(host, ":", metrics_port));
  if (!exposer.ok()) return Fail(exposer.status().ToString());
  (*exposer)->Serve(registry);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(absl::StrCat(host, ":", port), grpc::InsecureServerCredentials(), &bound_port);
  builder.SetMaxReceiveMessageSize(static_cast<int>(max_message_bytes));
  builder.RegisterService(service->get());
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || bound_port == 0) return Fail(absl::StrCat("cannot serve gRPC on ", host, ":", port));
  std::cerr << "flare-sim: serving gRPC on " << host << ":" << bound_port << ", metrics on " << host << ":"
            << (*exposer)->port() << "/metrics\n";

  int signal_number = 0;
  sigwait(&shutdown_signals, &signal_number);
  std::cerr << "flare-sim: " << strsignal(signal_number) << ", shutting down\n";
  server->GetHealthCheckService()->Shutdown();  // report NOT_SERVING while draining
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::microseconds(static_cast<int64_t>(shutdown_grace_s * 1e6)));
  server->Wait();
  std::cerr << "flare-sim: stopped\n";
  return 0;
}
