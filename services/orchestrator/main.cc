// flare-orchestrator: serves OrchestratorService (proto/flare/v1/orchestrator.proto), the gRPC
// health service, server reflection and Prometheus metrics. With --eval_tasks it also runs that
// evaluation at start (the docker compose farm's default job) and keeps serving afterwards.
// SIGTERM or SIGINT shuts it down gracefully.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <pthread.h>

#include <csignal>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/orchestrator/report.h"
#include "core/sim/task_spec.h"
#include "services/common/metrics.h"
#include "services/orchestrator/orch_metrics.h"
#include "services/orchestrator/orchestrator_service.h"

ABSL_FLAG(std::string, host, "0.0.0.0", "Address to bind the gRPC and metrics ports to.");
ABSL_FLAG(int, port, 50054, "gRPC port.");
ABSL_FLAG(int, metrics_port, 9104, "Prometheus metrics port (serves /metrics).");
ABSL_FLAG(std::string, sim, "", "flare-sim replicas, host:port,...; empty runs simulators in-process.");
ABSL_FLAG(std::string, policy, "", "flare-policy host:port; empty runs the policy in-process from --models.");
ABSL_FLAG(std::string, arbiter, "", "flare-arbiter host:port; empty runs the oracle in-process.");
ABSL_FLAG(std::string, arbiter_backend, "", "Arbiter backend for method 'flare' (empty: the arbiter's default).");
ABSL_FLAG(std::string, models, "", "Model directory for the in-process policy (default models/vla_lowdim).");
ABSL_FLAG(std::string, config_dir, "", "Task config directory; empty means the default.");
ABSL_FLAG(std::string, out_dir, "out/orchestrator", "Results database (results.sqlite), reports and videos.");
ABSL_FLAG(std::string, eval_tasks, "", "Run this evaluation at start: tasks, comma-separated.");
ABSL_FLAG(std::string, eval_methods, "retry,oracle", "Methods of the start-up evaluation.");
ABSL_FLAG(int, eval_trials, 10, "Trials per task of the start-up evaluation.");
ABSL_FLAG(std::string, eval_id, "compose", "Evaluation id of the start-up evaluation (resumed when known).");
ABSL_FLAG(int, eval_concurrency, 2, "Episodes at once in the start-up evaluation.");
ABSL_FLAG(int, eval_horizon, 0, "Step budget per episode of the start-up evaluation (0: the task's).");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-orchestrator: " << message << "\n";
  return 1;
}

std::vector<std::string> SplitList(const std::string& s) {
  std::vector<std::string> out;
  for (absl::string_view p : absl::StrSplit(s, ',', absl::SkipEmpty())) out.emplace_back(p);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-orchestrator: closed-loop FLARE episodes and evaluations over gRPC.");
  absl::ParseCommandLine(argc, argv);
  sigset_t shutdown_signals;
  sigemptyset(&shutdown_signals);
  sigaddset(&shutdown_signals, SIGTERM);
  sigaddset(&shutdown_signals, SIGINT);
  if (pthread_sigmask(SIG_BLOCK, &shutdown_signals, nullptr) != 0) return Fail("cannot block SIGTERM/SIGINT");

  const std::string host = absl::GetFlag(FLAGS_host);
  const std::string config_dir =
      absl::GetFlag(FLAGS_config_dir).empty() ? flare::sim::DefaultTaskConfigDir() : absl::GetFlag(FLAGS_config_dir);
  const std::string out_dir = absl::GetFlag(FLAGS_out_dir);
  std::error_code ec;
  std::filesystem::create_directories(out_dir, ec);
  if (ec) return Fail(absl::StrCat("cannot create ", out_dir, ": ", ec.message()));

  flare::orch::FarmOptions fo;
  fo.sim_addresses = SplitList(absl::GetFlag(FLAGS_sim));
  fo.policy_address = absl::GetFlag(FLAGS_policy);
  fo.arbiter_address = absl::GetFlag(FLAGS_arbiter);
  fo.arbiter_backend = absl::GetFlag(FLAGS_arbiter_backend);
  fo.model_dir = absl::GetFlag(FLAGS_models);
  fo.config_dir = config_dir;
  absl::StatusOr<flare::orch::FarmSetup> setup = flare::orch::MakeFarm(fo);
  if (!setup.ok()) return Fail(setup.status().ToString());

  flare::metrics::Registry registry;
  absl::StatusOr<std::unique_ptr<flare::orch::OrchestratorMetrics>> om = flare::orch::OrchestratorMetrics::Create(registry);
  if (!om.ok()) return Fail(om.status().ToString());
  (*om)->Attach(setup->links);
  absl::StatusOr<std::unique_ptr<flare::metrics::Exposer>> exposer =
      flare::metrics::Exposer::Start(absl::StrCat(host, ":", absl::GetFlag(FLAGS_metrics_port)));
  if (!exposer.ok()) return Fail(exposer.status().ToString());
  (*exposer)->Serve(registry);

  absl::StatusOr<std::unique_ptr<flare::orch::ResultsDb>> db = flare::orch::ResultsDb::Open(out_dir + "/results.sqlite");
  if (!db.ok()) return Fail(db.status().ToString());
  const std::string description = setup->description;
  auto service = std::make_unique<flare::orch::OrchestratorServiceImpl>(*setup, std::move(*db), config_dir, out_dir);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(absl::StrCat(host, ":", absl::GetFlag(FLAGS_port)), grpc::InsecureServerCredentials(),
                           &bound_port);
  builder.RegisterService(service.get());
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || bound_port == 0) return Fail(absl::StrCat("cannot serve gRPC on port ", absl::GetFlag(FLAGS_port)));
  std::cerr << "flare-orchestrator: serving gRPC on " << host << ":" << bound_port << ", metrics on " << host << ":"
            << (*exposer)->port() << "/metrics; " << description << "\n";

  std::thread startup_eval;
  if (!absl::GetFlag(FLAGS_eval_tasks).empty()) {
    startup_eval = std::thread([&] {
      flare::v1::RunEvaluationRequest req;
      req.set_evaluation_id(absl::GetFlag(FLAGS_eval_id));
      for (const std::string& t : SplitList(absl::GetFlag(FLAGS_eval_tasks))) req.add_task_ids(t);
      for (const std::string& m : SplitList(absl::GetFlag(FLAGS_eval_methods))) {
        absl::StatusOr<flare::orch::Method> pm = flare::orch::ParseMethod(m);
        if (!pm.ok()) {
          std::cerr << "flare-orchestrator: start-up evaluation: " << pm.status().message() << "\n";
          return;
        }
        req.add_methods(flare::orch::MethodToProto(*pm));
      }
      req.set_trials_per_task(absl::GetFlag(FLAGS_eval_trials));
      req.set_max_concurrent_episodes(absl::GetFlag(FLAGS_eval_concurrency));
      req.set_horizon_steps(absl::GetFlag(FLAGS_eval_horizon));
      auto stub = flare::v1::OrchestratorService::NewStub(
          grpc::CreateChannel(absl::StrCat("localhost:", bound_port), grpc::InsecureChannelCredentials()));
      grpc::ClientContext ctx;
      auto reader = stub->RunEvaluation(&ctx, req);
      flare::v1::EvaluationProgress p;
      while (reader->Read(&p)) {
        std::cerr << "flare-orchestrator: evaluation '" << p.evaluation_id() << "' " << p.episodes_done() << "/"
                  << p.episodes_total() << (p.finished() ? " finished" : "") << "\n";
      }
      grpc::Status st = reader->Finish();
      if (!st.ok()) std::cerr << "flare-orchestrator: start-up evaluation failed: " << st.error_message() << "\n";
    });
  }

  int signal_number = 0;
  sigwait(&shutdown_signals, &signal_number);
  std::cerr << "flare-orchestrator: " << strsignal(signal_number) << ", shutting down\n";
  server->GetHealthCheckService()->Shutdown();
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
  server->Wait();
  if (startup_eval.joinable()) startup_eval.join();
  std::cerr << "flare-orchestrator: stopped\n";
  return 0;
}
