// Developer tool: one closed-loop episode in-process (oracle monitor), printing every few steps
// the mode, the adapter, the coffee lid's angle and the hand's position relative to the machine;
// then the episode's first reset replayed outside the loop by a PolicyRunner (as `flare rollout`
// runs it), from the state the skill took over in and from the state one control step later.
//   flare_loop_probe TASK MODEL_DIR SEED [HORIZON] [EVERY] [TOPPLE_STEP OBJECT [RESET_BUDGET]]
#include <cstdio>
#include <cstdlib>
#include <filesystem>

#include "core/arbiter/arbiter.h"
#include "core/orchestrator/episode.h"
#include "core/orchestrator/inprocess.h"
#include "core/orchestrator/local_links.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/sim/task_logic.h"
#include "core/sim/task_spec.h"

int main(int argc, char** argv) {
  using namespace flare;
  if (argc < 4) return std::fprintf(stderr, "usage: %s TASK MODEL_DIR SEED [HORIZON] [EVERY] [TOPPLE_STEP OBJECT [RESET_BUDGET]]\n", argv[0]), 2;
  const std::string task_id = argv[1];
  auto task = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task_id);
  if (!task.ok()) return std::fprintf(stderr, "%s\n", task.status().ToString().c_str()), 1;
  auto policy = policy::Policy::Load(argv[2]);
  if (!policy.ok()) return std::fprintf(stderr, "%s\n", policy.status().ToString().c_str()), 1;
  auto catalog = arbiter::TaskCatalog::Load();
  if (!catalog.ok()) return std::fprintf(stderr, "%s\n", catalog.status().ToString().c_str()), 1;
  orch::InProcessSim sim(sim::DefaultTaskConfigDir());
  std::shared_ptr<policy::Policy> shared(std::move(*policy));
  orch::LocalPolicy link(shared);
  orch::OracleMonitor monitor(*catalog);
  orch::EpisodeSpec spec;
  spec.task_id = task_id;
  spec.method = orch::Method::kOracle;
  spec.seed = std::strtoull(argv[3], nullptr, 10);
  spec.task_adapter_id = task_id;
  for (const auto& skill : task->reset_skills) {  // the skills the model has an adapter for
    const std::string name = task_id + "_reset_" + skill.object;
    if (std::filesystem::exists(std::string(argv[2]) + "/adapters/" + name)) spec.reset_adapter_ids[skill.object] = name;
  }
  spec.horizon_steps = argc > 4 ? std::atoi(argv[4]) : 0;
  const int every = argc > 5 ? std::atoi(argv[5]) : 10;
  if (argc > 7) {  // a topple fault on OBJECT at STEP, as `flare eval --fault topple:STEP:OBJECT`
    orch::ScheduledFault f;
    f.step = std::atoi(argv[6]);
    f.fault = sim::Fault{sim::FaultKind::kToppleObject, argv[7], 0.1, spec.seed};
    spec.faults.push_back(f);
  }
  orch::RunnerOptions options;
  options.monitor_timing = orch::MonitorTiming::kLockstep;
  if (argc > 8) options.reset_budget_steps = std::atoi(argv[8]);  // as `flare eval --reset-budget`
  std::vector<double> takeover_state, one_step_later, previous_state;
  std::string reset_adapter;
  auto out = orch::RunEpisode(spec, *task, sim, link, &monitor, options, [&](const orch::StepInfo& info) {
    // The state the skill took over in: after the last task step before the first reset step.
    if (info.mode == orch::Mode::kReset && reset_adapter.empty()) {
      reset_adapter = info.adapter_id;
      takeover_state = previous_state;
      one_step_later = sim.env()->GetFlatState();
    }
    previous_state = sim.env()->GetFlatState();
    if (info.step % every != 0) return;
    const sim::Env* env = sim.env();
    const Pose X_WM = env->ObjectPose_W(task->placement.empty() ? "" : task->placement[0].object);
    const Eigen::Vector3d e_M = X_WM.q.inverse() * (env->EefPose_W().p - X_WM.p);
    // The first subtask's object (the pod, the cube) relative to the hand, in world axes, and its tilt.
    const std::string obj = task->subtasks.empty() ? "" : task->subtasks[0].object;
    const Pose X_WO = env->ObjectPose_W(obj);
    const Eigen::Vector3d o_E = X_WO.p - env->EefPose_W().p;
    std::printf("%4d %-8s %-32s lid %5.1f  hand_M (%.3f %.3f %.3f) grip %.3f  %s-hand (%.3f %.3f %.3f) tilt %4.0f\n",
                info.step, orch::ModeName(info.mode), info.adapter_id.c_str(), env->LidAngle_rad() * 180 / M_PI,
                e_M.x(), e_M.y(), e_M.z(), env->GripperOpening_m(), obj.c_str(), o_E.x(), o_E.y(), o_E.z(),
                sim::TiltFromUp_rad(X_WO) * 180 / M_PI);
  });
  if (!out.ok()) return std::fprintf(stderr, "%s\n", out.status().ToString().c_str()), 1;
  std::printf("success %d, steps %d, resets %d started, %d succeeded\n", out->success, out->steps, out->resets_started,
              out->resets_succeeded);
  if (reset_adapter.empty()) return 0;
  for (const auto& [name, state] : {std::pair<const char*, const std::vector<double>*>{"takeover", &takeover_state},
                                    {"one step later", &one_step_later}}) {
    auto env = sim::Env::Create(*task);
    if (!env.ok()) return std::fprintf(stderr, "%s\n", env.status().ToString().c_str()), 1;
    if (auto st = (*env)->SetFlatState(*state); !st.ok()) return std::fprintf(stderr, "%s\n", st.ToString().c_str()), 1;
    policy::PolicyRunner runner(shared.get(), reset_adapter, "", 0);  // the adapter's own instruction
    // Done as the loop's oracle says during that reset.
    std::string object;
    for (const auto& [o, a] : spec.reset_adapter_ids)
      if (a == reset_adapter) object = o;
    auto entry = (*catalog)->Find(task_id);
    if (!entry.ok()) return std::fprintf(stderr, "%s\n", entry.status().ToString().c_str()), 1;
    auto done = [&] { return (*entry)->oracle.VerdictFromEnv(**env, object).scene_valid; };
    int t = 0;
    for (; t < options.reset_budget_steps && !done(); ++t) {
      auto a = runner.Act((*env)->Observe(false));
      if (!a.ok()) return std::fprintf(stderr, "%s\n", a.status().ToString().c_str()), 1;
      if (auto r = (*env)->Step(*a); !r.ok()) return std::fprintf(stderr, "%s\n", r.status().ToString().c_str()), 1;
    }
    std::string holding;
    for (const auto& [p, holds] : (*env)->OodPredicates())
      if (holds) holding += " " + p;
    std::printf("replay from the %s state: %s after %d steps (lid %.1f deg%s%s)\n", name,
                done() ? "reset done" : "not done", t, (*env)->LidAngle_rad() * 180 / M_PI,
                holding.empty() ? "" : "; still holding:", holding.c_str());
  }
  return 0;
}
