// flare rollout: evaluates a policy adapter in-process against the simulator core (no gRPC).
#include <cstdio>

#include "absl/strings/str_format.h"
#include "cli/cli.h"
#include "core/sim/failure_asset.h"
#include "core/common/stats.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/reset/mining.h"
#include "core/sim/task_spec.h"

namespace flare::cli {
namespace {

int RunRollout(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"task", "model", "adapter", "n", "video", "video_count", "seed", "exec", "workers", "threads", "trace", "ensemble", "reset_skill", "assets", "trace_count", "from_failures", "fault", "stall_kick"}, {"home_arm", "settle"});
  auto fail = [](const absl::Status& s) {
    std::fprintf(stderr, "flare rollout: %s\n", s.ToString().c_str());
    return 1;
  };
  if (!args.ok()) return fail(args.status());
  if (!args->Has("task") || !args->Has("model")) return fail(absl::InvalidArgumentError("--task and --model are required"));
  auto n = args->GetInt("n", 50);
  auto seed = args->GetInt("seed", 100000);
  auto exec = args->GetInt("exec", 0);
  auto workers = args->GetInt("workers", 1);
  auto threads = args->GetInt("threads", 1);
  auto video_count = args->GetInt("video_count", 3);
  for (const absl::Status& s : {n.status(), seed.status(), exec.status(), workers.status(), threads.status(), video_count.status()}) {
    if (!s.ok()) return fail(s);
  }
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), args->Get("task"));
  if (!spec.ok()) return fail(spec.status());
  if (args->Has("reset_skill") != args->Has("assets")) {
    return fail(absl::InvalidArgumentError("--reset_skill S and --assets DIR go together"));
  }
  if (args->Has("settle") && !args->Has("from_failures")) {
    return fail(absl::InvalidArgumentError("--settle needs --from_failures DIR"));
  }
  if (args->Has("home_arm") && !args->Has("from_failures")) {
    return fail(absl::InvalidArgumentError("--home_arm needs --from_failures DIR"));
  }
  std::vector<std::vector<double>> start_states;
  if (args->Has("from_failures")) {
    // Start each episode from a mined failure's exact state (of the skill, with --reset_skill):
    // the states the skill meets in the closed loop, arm included unless --home_arm.
    auto mined = reset::ReadMinedFailures(args->Get("from_failures") + "/failures.jsonl", *spec);
    if (!mined.ok()) return fail(mined.status());
    auto states = reset::FailureStates(*mined, args->Get("reset_skill", ""));
    if (!states.ok()) return fail(states.status());
    if (states->empty()) {
      return fail(absl::NotFoundError(absl::StrCat("no reset failures", args->Has("reset_skill") ? " of " : "",
                                                   args->Get("reset_skill", ""), " in ", args->Get("from_failures"),
                                                   "/failures.jsonl")));
    }
    start_states = *std::move(states);
    std::printf("starting from %zu mined failure states%s%s\n", start_states.size(),
                args->Has("home_arm") ? ", the arm moved home" : "",
                args->Has("settle") ? ", settled with the arm held" : "");
  }
  if (args->Has("reset_skill")) {
    // The skill's own randomised reset environment: failure scenes built from the mined assets,
    // success by the skill's own condition (the paper's Table 4).
    auto assets = sim::ReadFailureAssetDir(args->Get("assets"), spec->id, args->Get("reset_skill"));
    if (!assets.ok()) return fail(assets.status());
    if (assets->empty()) {
      return fail(absl::NotFoundError(absl::StrCat("no failure assets of ", spec->id, " / ", args->Get("reset_skill"),
                                                   " in ", args->Get("assets"))));
    }
    auto reset_spec = sim::MakeResetTaskSpec(*spec, args->Get("reset_skill"), *std::move(assets));
    if (!reset_spec.ok()) return fail(reset_spec.status());
    spec = std::move(reset_spec);
  }
  policy::PolicyOptions po;
  po.num_threads = *threads;
  auto policy = policy::Policy::Load(args->Get("model"), po);
  if (!policy.ok()) return fail(policy.status());
  policy::RolloutOptions ro;
  ro.adapter_id = args->Get("adapter", args->Get("task"));
  ro.n = *n;
  ro.seed0 = static_cast<uint64_t>(*seed);
  ro.exec_steps = *exec;
  ro.workers = *workers;
  ro.video_dir = args->Get("video");
  ro.video_count = *video_count;
  ro.trace_dir = args->Get("trace");
  ro.start_states = std::move(start_states);
  ro.home_arm = args->Has("home_arm");
  ro.settle_start = args->Has("settle");
  auto trace_count = args->GetInt("trace_count", ro.trace_count);
  if (!trace_count.ok()) return fail(trace_count.status());
  ro.trace_count = *trace_count;
  if (args->Has("fault")) {
    auto faults = ParseFaultList(args->Get("fault"));
    if (!faults.ok()) return fail(faults.status());
    ro.faults = *std::move(faults);
  }
  if (args->Has("stall_kick")) {
    auto kick = sim::ParseStallKick(args->Get("stall_kick"));
    if (!kick.ok()) return fail(kick.status());
    ro.stall_kick = *kick;
  }
  auto ensemble = args->GetDouble("ensemble", -1);
  if (!ensemble.ok()) return fail(ensemble.status());
  ro.ensemble_m = *ensemble;
  Progress progress(absl::StrFormat("rollout %s/%s", spec->id, ro.adapter_id), ro.n);
  ro.on_episode = [&](int done, int ok) { progress.Update(done, absl::StrFormat("success %d/%d", ok, done)); };
  auto r = policy::RunRollouts(policy->get(), *spec, ro);
  progress.Finish();
  if (!r.ok()) return fail(r.status());
  double steps = 0;
  int kicks = 0, kicked = 0, kicked_ok = 0;
  for (const auto& e : r->episodes) {
    steps += e.steps;
    kicks += e.stall_kicks;
    kicked += e.stall_kicks > 0;
    kicked_ok += e.stall_kicks > 0 && e.success;
  }
  if (ro.stall_kick.still_steps > 0) {
    std::printf("stall kicks: %d in %d episodes, %d of which succeeded\n", kicks, kicked, kicked_ok);
  }
  std::printf("task %s adapter %s: %d/%d successes, %.1f%% (Wilson 95%% [%.1f, %.1f]); mean %.0f steps; "
              "inference p50 %.2f ms p99 %.2f ms over %zu calls; %.1f s\n",
              spec->id.c_str(), ro.adapter_id.c_str(), r->successes, r->trials, 100.0 * r->successes / r->trials,
              100 * r->wilson95.lo, 100 * r->wilson95.hi, steps / r->trials,
              1e3 * Quantile(r->inference_latencies_s, 0.5), 1e3 * Quantile(r->inference_latencies_s, 0.99),
              r->inference_latencies_s.size(), r->seconds);
  return 0;
}

const CommandRegistrar kReg("rollout",
                            "rollout --task T --model DIR [--adapter NAME] [--n 50] [--video DIR] [--trace DIR --trace_count N] [--exec K] [--ensemble M] [--reset_skill S --assets DIR] [--from_failures MINE_DIR [--home_arm] [--settle]] [--fault KIND:STEP[:OBJECT[:M]]] [--stall_kick STILL[:M[:GRIP]]] [--workers W]\n"
                            "                                 run a policy adapter in-process on the simulator; success rate with its Wilson interval",
                            &RunRollout);

}  // namespace
}  // namespace flare::cli
