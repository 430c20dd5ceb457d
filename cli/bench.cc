// flare bench sim: simulator throughput, controller overhead and render cost, per task.
#include <chrono>
#include <cstdio>

#include "absl/strings/str_split.h"
#include "cli/cli.h"
#include "cli/bench_grpc.h"
#include "core/common/stats.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/model_builder.h"

namespace flare::cli {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare bench: %s\n", s.ToString().c_str());
  return 1;
}

// Env::Create wall time (best of 3) with the task's own model, and with its <size> element set
// to `size_xml` (the 5000 / 5000 that the models had until session 9), in the same run.
absl::StatusOr<std::pair<double, double>> CreateSeconds(const sim::TaskSpec& spec, const std::string& size_xml) {
  sim::EnvOptions old_size;
  auto xml = sim::WithSizeElement(sim::BuildModel(spec).xml, size_xml);
  if (!xml.ok()) return xml.status();
  old_size.model_xml_override = *std::move(xml);
  double own_s = 1e9, old_s = 1e9;
  for (int rep = 0; rep < 3; ++rep) {
    for (const sim::EnvOptions& o : {sim::EnvOptions{}, old_size}) {
      const auto t0 = Clock::now();
      auto env = sim::Env::Create(spec, o);
      if (!env.ok()) return env.status();
      double& best = o.model_xml_override.empty() ? own_s : old_s;
      best = std::min(best, Seconds(t0, Clock::now()));
    }
  }
  return std::make_pair(own_s, old_s);
}

}  // namespace

int RunBench(const std::vector<std::string>& argv) {
  if (argv.empty() || argv[0] != "sim") {
    std::fprintf(stderr, "usage: flare bench sim [--steps N] [--tasks T1,T2] [--grpc_steps N]\n");
    return 2;
  }
  auto args = ParseArgs({argv.begin() + 1, argv.end()}, {"steps", "tasks", "grpc_steps", "render_steps"}, {});
  if (!args.ok()) return Fail(args.status());
  auto steps = args->GetInt("steps", 200);
  auto render_steps = args->GetInt("render_steps", 40);
  auto grpc_steps = args->GetInt("grpc_steps", 500);
  if (!steps.ok() || !render_steps.ok() || !grpc_steps.ok()) return Fail(absl::InvalidArgumentError("bad number"));
  std::vector<std::string> ids;
  if (args->Has("tasks")) {
    ids = absl::StrSplit(args->Get("tasks"), ',');
  } else {
    auto all = sim::ListTaskIds(sim::DefaultTaskConfigDir());
    if (!all.ok()) return Fail(all.status());
    ids = *all;
  }
  std::printf("| task | control steps/s (no render) | control steps/s (2 x 84x84 render) | control step / 25 mj_step "
              "| render 2 cameras (ms) | Env::Create (ms) | with nconmax = njmax = 5000 (ms) |\n|---|---|---|---|---|---|---|\n");
  for (const auto& id : ids) {
    auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), id);
    if (!spec.ok()) return Fail(spec.status());
    auto env_or = sim::Env::Create(*spec);
    if (!env_or.ok()) return Fail(env_or.status());
    sim::Env& env = **env_or;
    // Record a realistic action sequence from the expert, then time replays of it.
    if (auto s = env.Reset(1); !s.ok()) return Fail(s);
    const std::vector<double> start = env.GetState();
    auto expert = sim::ScriptedExpert::Create(*spec, 1);
    std::vector<sim::Action> actions;
    for (int t = 0; t < *steps; ++t) {
      actions.push_back((*expert)->Act(env));
      if (!env.Step(actions.back()).ok()) break;
    }
    const int n = static_cast<int>(actions.size());
    // (a) control steps without rendering (best of 3), logging the controls applied.
    std::vector<double> controls;
    double control_s = 1e9, physics_s = 1e9;
    for (int rep = 0; rep < 3; ++rep) {
      if (auto s = env.SetState(start); !s.ok()) return Fail(s);
      controls.clear();
      env.SetControlLog(&controls);
      auto t0 = Clock::now();
      for (const auto& a : actions) (void)env.Step(a);
      control_s = std::min(control_s, Seconds(t0, Clock::now()));
      env.SetControlLog(nullptr);
      // (b) bare mj_step calls with the same controls from the same state: the same trajectory.
      (void)env.SetState(start);
      t0 = Clock::now();
      env.ReplayPhysicsOnly(controls);
      physics_s = std::min(physics_s, Seconds(t0, Clock::now()));
    }
    // (c) control steps with both cameras rendered at 84 x 84 after each.
    (void)env.SetState(start);
    const int nr = std::min(n, *render_steps);
    double render_s = 0;
    auto t0 = Clock::now();
    for (int t = 0; t < nr; ++t) {
      (void)env.Step(actions[t]);
      auto r0 = Clock::now();
      (void)env.Render("agentview", 84, 84);
      (void)env.Render("robot0_eye_in_hand", 84, 84);
      render_s += Seconds(r0, Clock::now());
    }
    const double with_render_s = Seconds(t0, Clock::now());
    auto create_s = CreateSeconds(*spec, "<size nconmax=\"5000\" njmax=\"5000\"/>");
    if (!create_s.ok()) return Fail(create_s.status());
    std::printf("| %s | %.0f | %.1f | %.3f | %.2f | %.0f | %.0f |\n", id.c_str(), n / control_s, nr / with_render_s,
                control_s / physics_s, 1000.0 * render_s / nr, 1000.0 * create_s->first, 1000.0 * create_s->second);
    std::fflush(stdout);
  }
  return RunGrpcStepBench(ids.front(), *grpc_steps);
}

}  // namespace flare::cli
