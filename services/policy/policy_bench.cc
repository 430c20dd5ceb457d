// flare_policy_bench: the policy's serving figures for docs/benchmarks.md, all measured in one run on
// one machine so they compare as ratios:
//   - Infer latency p50/p99, in-process (Policy::Infer) and over gRPC on loopback (unary Infer)
//   - adapter switch: latency of a request naming another adapter than the one before it, against one
//     naming the same adapter (per-request adapters: no switch work), and Merge() for the merged mode
//   - adapter load time from disk (LoadAdapter: read, validate, convert)
//   - throughput of 8 concurrent sessions on 4 adapters against 8 sessions on 1 adapter (batched server)
// Usage: flare_policy_bench --model DIR [--requests N] [--seconds S]
#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "absl/flags/flag.h"
#include "core/common/clock.h"
#include "absl/flags/parse.h"
#include "core/common/stats.h"
#include "core/policy/batcher.h"
#include "core/policy/policy.h"
#include "core/sim/still.h"
#include "services/common/metrics.h"
#include "services/policy/policy_service.h"

ABSL_FLAG(std::string, model, "models/vla_lowdim", "Backbone directory with adapters/ below it.");
ABSL_FLAG(int, requests, 2000, "Requests per latency measurement.");
ABSL_FLAG(double, seconds, 5.0, "Duration of each throughput measurement.");
ABSL_FLAG(int, max_batch, 16, "Server batching limit.");
ABSL_FLAG(double, max_batch_delay_ms, 0.0, "Server batching delay.");

namespace {

using flare::policy::InferRequest;
using flare::policy::Policy;

using ::flare::NowS;

// Set from the loaded model: a model trained with --still_cap_steps reads the hand's held-still count.
bool g_send_still_steps = false;

InferRequest SampleRequest(const std::string& adapter, int i) {
  InferRequest r;
  r.adapter_id = adapter;
  const double x = 0.01 * (i % 17);
  r.low_dim["robot0_eef_pos"] = {-0.1 + x, 0.0, 1.0};
  r.low_dim["robot0_eef_quat"] = {1, 0, 0, 0};
  r.low_dim["robot0_gripper_qpos"] = {0.02, -0.02};
  r.low_dim["object"] = {0.0, 0.1, 0.82, 0, 0, 0, 1, 0.1, -0.1, 0.82, 0, 0, 0, 1};
  if (g_send_still_steps) r.low_dim[flare::sim::kStillStepsKey] = {static_cast<double>(i % 5)};
  return r;
}

flare::v1::InferRequest ToWire(const InferRequest& r) {
  flare::v1::InferRequest w;
  w.set_adapter_id(r.adapter_id);
  for (const auto& [k, v] : r.low_dim) (*w.mutable_observation()->mutable_low_dim())[k].mutable_values()->Add(v.begin(), v.end());
  return w;
}

void Report(const char* what, const std::vector<double>& s) {
  std::printf("%-58s p50 %8.3f ms  p99 %8.3f ms  (n=%zu)\n", what, 1e3 * flare::Quantile(s, 0.5),
              1e3 * flare::Quantile(s, 0.99), s.size());
}

}  // namespace

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  const std::string model = absl::GetFlag(FLAGS_model);
  const int n = absl::GetFlag(FLAGS_requests);
  auto policy_or = Policy::Load(model);
  if (!policy_or.ok()) {
    std::fprintf(stderr, "%s\n", policy_or.status().ToString().c_str());
    return 1;
  }
  Policy& policy = **policy_or;
  std::vector<std::string> adapters;
  for (const auto& a : policy.ListAdapters()) adapters.push_back(a.adapter_id);
  if (adapters.empty()) {
    std::fprintf(stderr, "no adapters under %s\n", policy.adapter_root().c_str());
    return 1;
  }
  while (adapters.size() < 4) adapters.push_back(adapters[adapters.size() % adapters.size()]);
  std::printf("model %s, %zu adapters loaded, chunk %d, hidden %d\n", model.c_str(), policy.ListAdapters().size(),
              policy.config().chunk, policy.config().hidden);

  // In-process latency: same adapter every time, then alternating adapters. A request the model
  // refuses would time an error path, so the warm-up checks every kind of request first.
  g_send_still_steps = policy.config().still_cap_steps > 0;
  for (const std::string& id : {adapters[0], adapters[1], std::string(flare::policy::kBaseAdapterId)}) {
    auto r = policy.Infer(SampleRequest(id, 0));
    if (!r.ok()) {
      std::fprintf(stderr, "the sample request fails on adapter %s: %s\n", id.c_str(), r.status().ToString().c_str());
      return 1;
    }
  }
  for (int i = 0; i < 50; ++i) (void)policy.Infer(SampleRequest(adapters[0], i));
  std::vector<double> same, alternating, merged_t, base_t;
  for (int i = 0; i < n; ++i) {
    const double t0 = NowS();
    (void)policy.Infer(SampleRequest(adapters[0], i));
    same.push_back(NowS() - t0);
  }
  for (int i = 0; i < n; ++i) {
    const double t0 = NowS();
    (void)policy.Infer(SampleRequest(adapters[i % 2 == 0 ? 0 : 1], i));
    alternating.push_back(NowS() - t0);
  }
  for (int i = 0; i < n; ++i) {
    const double t0 = NowS();
    (void)policy.Infer(SampleRequest(flare::policy::kBaseAdapterId, i));
    base_t.push_back(NowS() - t0);
  }
  std::vector<double> merge_s;
  for (int i = 0; i < 200; ++i) {
    const double t0 = NowS();
    (void)policy.Merge(adapters[i % 2]);
    merge_s.push_back(NowS() - t0);
  }
  (void)policy.Merge(adapters[0]);
  for (int i = 0; i < n; ++i) {
    const double t0 = NowS();
    (void)policy.Infer(SampleRequest(adapters[0], i));
    merged_t.push_back(NowS() - t0);
  }
  policy.Unmerge();
  Report("in-process Infer, bare backbone", base_t);
  Report("in-process Infer, one adapter (unmerged LoRA)", same);
  Report("in-process Infer, adapter merged", merged_t);
  Report("in-process Infer, adapter switched every request", alternating);
  std::printf("%-58s %+8.3f ms\n", "adapter switch cost (p50 alternating - p50 same)",
              1e3 * (flare::Quantile(alternating, 0.5) - flare::Quantile(same, 0.5)));
  Report("merged-mode swap: Merge() of another adapter", merge_s);

  // Load time from disk.
  std::vector<double> load_s;
  const auto info = policy.GetAdapter(adapters[0]);
  for (int i = 0; i < 50; ++i) {
    const double t0 = NowS();
    auto r = policy.LoadAdapter("bench_load", info->path, true);
    load_s.push_back(NowS() - t0);
    if (!r.ok()) {
      std::fprintf(stderr, "%s\n", r.status().ToString().c_str());
      return 1;
    }
  }
  (void)policy.UnloadAdapter("bench_load");
  Report("LoadAdapter from disk (read + validate + to tensors)", load_s);
  std::printf("%-58s %lld params, %lld bytes\n", "adapter size", static_cast<long long>(info->parameter_count),
              static_cast<long long>(info->memory_bytes));

  // The batcher alone (no gRPC): one client, then 8 client threads.
  {
    flare::policy::BatcherOptions bopt;
    bopt.max_batch = absl::GetFlag(FLAGS_max_batch);
    bopt.max_delay = absl::Microseconds(static_cast<int64_t>(absl::GetFlag(FLAGS_max_batch_delay_ms) * 1000));
    flare::policy::Batcher batcher(&policy, bopt);
    std::vector<double> bt;
    for (int i = 0; i < n; ++i) {
      const double t0 = NowS();
      (void)batcher.Infer(SampleRequest(adapters[0], i));
      bt.push_back(NowS() - t0);
    }
    Report("in-process Batcher::Infer, 1 client", bt);
  }

  // gRPC on loopback.
  flare::metrics::Registry registry;
  flare::policy::BatcherOptions bo;
  bo.max_batch = absl::GetFlag(FLAGS_max_batch);
  bo.max_delay = absl::Microseconds(static_cast<int64_t>(absl::GetFlag(FLAGS_max_batch_delay_ms) * 1000));
  auto service = flare::services::PolicyServiceImpl::Create(&policy, bo, registry);
  if (!service.ok()) return 1;
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(service->get());
  auto server = builder.BuildAndStart();
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials());
  auto stub = flare::v1::PolicyService::NewStub(channel);
  std::vector<double> grpc_t;
  for (int i = 0; i < n + 50; ++i) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    flare::v1::InferResponse resp;
    const auto req = ToWire(SampleRequest(adapters[0], i));
    const double t0 = NowS();
    grpc::Status s = stub->Infer(&ctx, req, &resp);
    if (i >= 50) grpc_t.push_back(NowS() - t0);
    if (!s.ok()) {
      std::fprintf(stderr, "gRPC Infer: %s\n", s.error_message().c_str());
      return 1;
    }
  }
  Report("gRPC unary Infer on loopback (batching server, 1 client)", grpc_t);

  // Throughput: 8 sessions (one InferStream each) on 4 adapters vs on 1 adapter.
  auto throughput = [&](int distinct) {
    std::atomic<bool> stop{false};
    std::atomic<int64_t> done{0};
    std::vector<std::thread> threads;
    for (int s = 0; s < 8; ++s) {
      threads.emplace_back([&, s] {
        grpc::ClientContext ctx;
        auto stream = stub->InferStream(&ctx);
        const auto req = ToWire(SampleRequest(adapters[s % distinct], s));
        flare::v1::InferResponse resp;
        while (!stop) {
          if (!stream->Write(req) || !stream->Read(&resp)) break;
          ++done;
        }
        stream->WritesDone();
        (void)stream->Finish();
      });
    }
    const double secs = absl::GetFlag(FLAGS_seconds);
    std::this_thread::sleep_for(std::chrono::duration<double>(0.3));
    const int64_t d0 = done;
    const double t0 = NowS();
    std::this_thread::sleep_for(std::chrono::duration<double>(secs));
    const double rate = (done - d0) / (NowS() - t0);
    stop = true;
    for (auto& t : threads) t.join();
    return rate;
  };
  (void)throughput(4);  // warm-up: threads, channels, instruction cache
  // Interleaved rounds, medians: the machine is shared, so single rounds drift.
  std::vector<double> ones, fours;
  for (int round = 0; round < 3; ++round) {
    ones.push_back(throughput(1));
    fours.push_back(throughput(4));
  }
  const double one = flare::Quantile(ones, 0.5), four = flare::Quantile(fours, 0.5);
  std::printf("%-58s %8.1f req/s (rounds:", "8 sessions on 1 adapter, median of 3", one);
  for (double v : ones) std::printf(" %.0f", v);
  std::printf(")\n%-58s %8.1f req/s (rounds:", "8 sessions on 4 adapters, median of 3", four);
  for (double v : fours) std::printf(" %.0f", v);
  std::printf(")\n%-58s %8.3f\n", "throughput ratio 4 adapters / 1 adapter", four / one);
  server->Shutdown();
  return 0;
}
