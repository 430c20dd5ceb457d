// The gRPC half of `flare bench sim`: one Step round trip over a loopback stream against the
// same step in-process, both on the same task and action sequence.
#include "cli/bench_grpc.h"

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdio>

#include "core/common/stats.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "flare/v1/sim.grpc.pb.h"
#include "services/common/metrics.h"
#include "services/sim/sim_service.h"

namespace flare::cli {
namespace {
using Clock = std::chrono::steady_clock;
double Us(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::micro>(b - a).count(); }
}  // namespace

int RunGrpcStepBench(const std::string& task_id, int steps) {
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task_id);
  if (!spec.ok()) {
    std::fprintf(stderr, "flare bench: %s\n", spec.status().ToString().c_str());
    return 1;
  }
  // In-process baseline: the expert's actions, replayed step by step.
  auto env = sim::Env::Create(*spec);
  if (!env.ok()) return 1;
  (void)(*env)->Reset(3);
  auto expert = sim::ScriptedExpert::Create(*spec, 3);
  std::vector<sim::Action> actions;
  std::vector<double> local_us;
  for (int t = 0; t < steps; ++t) {
    const sim::Action a = (*expert)->Act(**env);
    actions.push_back(a);
    auto t0 = Clock::now();
    auto r = (*env)->Step(a);
    (void)(*env)->Observe(false);
    local_us.push_back(Us(t0, Clock::now()));
    if (!r.ok() || r->done) break;
  }

  // The same steps through flare-sim's service on loopback.
  metrics::Registry registry;
  auto service = services::SimServiceImpl::Create({}, registry);
  if (!service.ok()) {
    std::fprintf(stderr, "flare bench: %s\n", service.status().ToString().c_str());
    return 1;
  }
  int port = 0;
  grpc::ServerBuilder builder;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(service->get());
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials());
  auto stub = v1::SimService::NewStub(channel);
  v1::CreateSessionResponse created;
  {
    grpc::ClientContext ctx;
    v1::CreateSessionRequest req;
    req.set_task_id(task_id);
    if (auto s = stub->CreateSession(&ctx, req, &created); !s.ok()) {
      std::fprintf(stderr, "flare bench: CreateSession: %s\n", s.error_message().c_str());
      return 1;
    }
  }
  {
    grpc::ClientContext ctx;
    v1::ResetRequest req;
    v1::ResetResponse resp;
    req.set_session_id(created.session_id());
    req.set_seed(3);
    (void)stub->Reset(&ctx, req, &resp);
  }
  std::vector<double> grpc_us;
  {
    grpc::ClientContext ctx;
    auto stream = stub->Step(&ctx);
    for (const auto& a : actions) {
      v1::StepRequest req;
      req.set_session_id(created.session_id());
      for (double v : a) req.mutable_action()->add_values(v);
      v1::StepResponse resp;
      auto t0 = Clock::now();
      if (!stream->Write(req) || !stream->Read(&resp)) break;
      grpc_us.push_back(Us(t0, Clock::now()));
    }
    stream->WritesDone();
    (void)stream->Finish();
  }
  server->Shutdown();
  const double l50 = Quantile(local_us, 0.5), l99 = Quantile(local_us, 0.99);
  const double g50 = Quantile(grpc_us, 0.5), g99 = Quantile(grpc_us, 0.99);
  std::printf("\nStep round trip on %s, %zu steps (no images)\n\n", task_id.c_str(), grpc_us.size());
  std::printf("| path | p50 (us) | p99 (us) |\n|---|---|---|\n");
  std::printf("| in-process Env::Step + Observe | %.0f | %.0f |\n", l50, l99);
  std::printf("| gRPC bidi stream on loopback | %.0f | %.0f |\n", g50, g99);
  std::printf("| ratio gRPC / in-process | %.2f | %.2f |\n", g50 / l50, g99 / l99);
  return 0;
}

}  // namespace flare::cli
