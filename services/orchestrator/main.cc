// flare-orchestrator: serves OrchestratorService (proto/flare/v1/orchestrator.proto), the gRPC
// health service, server reflection and Prometheus metrics. With --eval_tasks it also runs that
// evaluation at start (the docker compose farm's default job) and keeps serving afterwards.
// Optionally over TLS and with a bearer token (services/common/server_flags.h); --tls_ca and the
// token reach secured sim/policy/arbiter services. SIGTERM or SIGINT shuts it down gracefully.
#include <grpcpp/grpcpp.h>

#include <chrono>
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
#include "services/common/server_flags.h"
#include "services/orchestrator/orch_metrics.h"
#include "services/orchestrator/orchestrator_service.h"

// Requests are evaluation specs and ids; the limit bounds abuse.
FLARE_SERVER_FLAGS(/*port=*/50054, /*metrics_port=*/9104, /*max_message_bytes=*/int64_t{16} << 20);
ABSL_FLAG(std::string, tls_ca, "",
          "PEM roots trusted for --sim/--policy/--arbiter: reach them over TLS (presenting --tls_cert/--tls_key "
          "as the client certificate when given, for services with --tls_client_ca); empty: plaintext.");
ABSL_FLAG(std::string, tls_server_name, "",
          "Name checked against the certificates of --sim/--policy/--arbiter (and this server's own, for the "
          "start-up evaluation) instead of the address host, e.g. when replicas are given by IP.");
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
ABSL_FLAG(double, eval_timeout_s, 24 * 3600.0, "Deadline of the start-up evaluation's stream.");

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
  absl::StatusOr<flare::services::ServerOptions> server_options =
      flare::services::ServerOptionsFromFlags("flare-orchestrator");
  if (!server_options.ok()) return Fail(server_options.status().ToString());
  // The links to sim, policy and arbiter: the same token (one per farm); TLS when --tls_ca is given.
  flare::services::ClientSecurityFiles link_files;
  link_files.tls_ca_file = absl::GetFlag(FLAGS_tls_ca);
  if (!link_files.tls_ca_file.empty()) {
    link_files.tls_cert_file = absl::GetFlag(FLAGS_tls_cert);
    link_files.tls_key_file = absl::GetFlag(FLAGS_tls_key);
  }
  link_files.tls_server_name = absl::GetFlag(FLAGS_tls_server_name);
  link_files.auth_token_file = absl::GetFlag(FLAGS_auth_token_file);
  absl::StatusOr<flare::services::ClientSecurity> link_security = flare::services::LoadClientSecurity(link_files);
  if (!link_security.ok()) return Fail(link_security.status().ToString());
  absl::StatusOr<flare::services::ShutdownSignals> signals = flare::services::ShutdownSignals::Block();
  if (!signals.ok()) return Fail(signals.status().ToString());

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
  fo.security = *link_security;
  absl::StatusOr<flare::orch::FarmSetup> setup = flare::orch::MakeFarm(fo);
  if (!setup.ok()) return Fail(setup.status().ToString());

  flare::metrics::Registry registry;
  absl::StatusOr<std::unique_ptr<flare::orch::OrchestratorMetrics>> om = flare::orch::OrchestratorMetrics::Create(registry);
  if (!om.ok()) return Fail(om.status().ToString());
  (*om)->Attach(setup->links);
  absl::StatusOr<std::unique_ptr<flare::orch::ResultsDb>> db = flare::orch::ResultsDb::Open(out_dir + "/results.sqlite");
  if (!db.ok()) return Fail(db.status().ToString());
  const std::string description = setup->description;
  auto service = std::make_unique<flare::orch::OrchestratorServiceImpl>(*setup, std::move(*db), config_dir, out_dir);

  auto server = flare::services::GrpcServer::Start(*server_options, {service.get()}, &registry);
  if (!server.ok()) return Fail(server.status().ToString());
  std::cerr << "flare-orchestrator: " << (*server)->Describe() << "; " << description << "\n";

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
      // This server, as any client reaches it: its own token, and over TLS trusting --tls_ca (else
      // its own certificate, when self-signed) and presenting its certificate where mTLS is on.
      flare::services::ClientSecurity self;
      self.auth_token = server_options->security.auth_token;
      if (server_options->security.tls()) {
        self.tls = true;
        self.root_certs_pem = link_security->root_certs_pem.empty() ? server_options->security.cert_chain_pem
                                                                    : link_security->root_certs_pem;
        self.cert_chain_pem = server_options->security.cert_chain_pem;
        self.private_key_pem = server_options->security.private_key_pem;
        self.server_name = absl::GetFlag(FLAGS_tls_server_name);
      }
      auto stub = flare::v1::OrchestratorService::NewStub(
          flare::services::MakeChannel(absl::StrCat("localhost:", (*server)->port()), self));
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() +
                       std::chrono::microseconds(static_cast<int64_t>(absl::GetFlag(FLAGS_eval_timeout_s) * 1e6)));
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

  std::cerr << "flare-orchestrator: " << signals->Wait() << ", shutting down\n";
  (*server)->Shutdown();
  if (startup_eval.joinable()) startup_eval.join();
  std::cerr << "flare-orchestrator: stopped\n";
  return 0;
}
