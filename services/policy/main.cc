// flare-policy: serves PolicyService (proto/flare/v1/policy.proto), the standard gRPC health service
// and server reflection, and Prometheus metrics at http://<host>:<metrics_port>/metrics.
// SIGTERM or SIGINT shuts it down gracefully: in-flight calls get --shutdown_grace_s to finish.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <pthread.h>

#include <chrono>
#include <csignal>
#include <cstring>
#include <iostream>
#include <memory>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "core/common/paths.h"
#include "core/policy/policy.h"
#include "services/common/metrics.h"
#include "services/policy/policy_service.h"

ABSL_FLAG(std::string, host, "0.0.0.0", "Address to bind the gRPC and metrics ports to.");
ABSL_FLAG(int, port, 50052, "gRPC port.");
ABSL_FLAG(int, metrics_port, 9102, "Prometheus metrics port (serves /metrics).");
ABSL_FLAG(std::string, model, "", "Backbone directory (policy_config.json, model.safetensors); empty: <root>/models/vla_lowdim.");
ABSL_FLAG(std::string, adapter_root, "", "Directory adapters are loaded from; empty: <model>/adapters.");
ABSL_FLAG(bool, load_all_adapters, true, "Load every adapter under the adapter root at start.");
ABSL_FLAG(int, max_batch, 16, "Most requests per forward pass.");
ABSL_FLAG(double, max_batch_delay_ms, 0.0, "Longest a request waits for others to join its batch.");
ABSL_FLAG(int, threads, 1, "libtorch intra-op threads.");
ABSL_FLAG(double, shutdown_grace_s, 5.0, "On SIGTERM/SIGINT, seconds in-flight calls get before cancellation.");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-policy: " << message << "\n";
  return 1;
}

bool ValidPort(int port) { return port >= 0 && port <= 65535; }

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-policy: the FLARE policy backbone and its LoRA adapters as a gRPC service.");
  absl::ParseCommandLine(argc, argv);
  const std::string host = absl::GetFlag(FLAGS_host);
  const int port = absl::GetFlag(FLAGS_port), metrics_port = absl::GetFlag(FLAGS_metrics_port);
  if (!ValidPort(port)) return Fail(absl::StrCat("--port=", port, " is not a TCP port"));
  if (!ValidPort(metrics_port)) return Fail(absl::StrCat("--metrics_port=", metrics_port, " is not a TCP port"));
  if (absl::GetFlag(FLAGS_max_batch) < 1) return Fail("--max_batch must be at least 1");
  if (!(absl::GetFlag(FLAGS_max_batch_delay_ms) >= 0)) return Fail("--max_batch_delay_ms must be >= 0");

  sigset_t shutdown_signals;
  sigemptyset(&shutdown_signals);
  sigaddset(&shutdown_signals, SIGTERM);
  sigaddset(&shutdown_signals, SIGINT);
  if (pthread_sigmask(SIG_BLOCK, &shutdown_signals, nullptr) != 0) return Fail("cannot block SIGTERM/SIGINT");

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
  auto exposer = flare::metrics::Exposer::Start(absl::StrCat(host, ":", metrics_port));
  if (!exposer.ok()) return Fail(exposer.status().ToString());
  (*exposer)->Serve(registry);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(absl::StrCat(host, ":", port), grpc::InsecureServerCredentials(), &bound_port);
  builder.RegisterService(service->get());
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || bound_port == 0) return Fail(absl::StrCat("cannot serve gRPC on ", host, ":", port));
  std::cerr << "flare-policy: " << (*policy)->ListAdapters().size() << " adapters from " << (*policy)->adapter_root()
            << "; serving gRPC on " << host << ":" << bound_port << ", metrics on " << host << ":" << (*exposer)->port()
            << "/metrics\n";

  int signal_number = 0;
  sigwait(&shutdown_signals, &signal_number);
  std::cerr << "flare-policy: " << strsignal(signal_number) << ", shutting down\n";
  server->GetHealthCheckService()->Shutdown();
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::microseconds(static_cast<int64_t>(absl::GetFlag(FLAGS_shutdown_grace_s) * 1e6)));
  server->Wait();
  std::cerr << "flare-policy: stopped\n";
  return 0;
}
