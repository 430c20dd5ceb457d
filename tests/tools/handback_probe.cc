// Developer tool: how well a task adapter takes over after a reset, apart from how well the reset
// skill is learned. For each seed the skill's scripted expert resets a failure scene of
// ASSET_DIR until the skill's success (for a skill with hand_home_tol_m: with the hand back home),
// then the task's adapter runs from that state in the task's own environment for HORIZON steps.
//   flare_handback_probe TASK SKILL ASSET_DIR MODEL_DIR [N] [HORIZON] [FIRST_SEED] [HOME]
// With HOME = 1 the arm is moved home (Env::HomeArm) before the task starts: what the scene alone
// leaves the task, apart from where the hand is.
// Prints one line per seed and the share of task successes over the successful resets (Wilson 95%).
#include <cstdio>
#include <cstdlib>

#include "core/common/stats.h"
#include "core/sim/model_builder.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/failure_scene.h"
#include "core/sim/task_logic.h"
#include "core/sim/task_spec.h"

int main(int argc, char** argv) {
  using namespace flare;
  if (argc < 5) {
    return std::fprintf(stderr, "usage: %s TASK SKILL ASSET_DIR MODEL_DIR [N] [HORIZON] [FIRST_SEED] [HOME]\n", argv[0]), 2;
  }
  auto fail = [](const absl::Status& s) { return std::fprintf(stderr, "%s\n", s.ToString().c_str()), 1; };
  const std::string task_id = argv[1], skill = argv[2];
  const int n = argc > 5 ? std::atoi(argv[5]) : 20;
  const int horizon = argc > 6 ? std::atoi(argv[6]) : 500;
  const uint64_t first_seed = argc > 7 ? std::strtoull(argv[7], nullptr, 10) : 0;
  const int home = argc > 8 ? std::atoi(argv[8]) : 0;  // 2: the task's own scene (a check of this tool)
  auto task = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task_id);
  if (!task.ok()) return fail(task.status());
  auto assets = sim::ReadFailureAssetDir(argv[3], task_id, skill);
  if (!assets.ok()) return fail(assets.status());
  auto reset_spec = sim::MakeResetTaskSpec(*task, skill, *assets);
  if (!reset_spec.ok()) return fail(reset_spec.status());
  auto policy = policy::Policy::Load(argv[4]);
  if (!policy.ok()) return fail(policy.status());
  auto reset_env = sim::Env::Create(*reset_spec);
  if (!reset_env.ok()) return fail(reset_env.status());
  auto task_env = sim::Env::Create(*task);
  if (!task_env.ok()) return fail(task_env.status());
  int resets = 0, tasks = 0;
  for (int k = 0; k < n; ++k) {
    const uint64_t seed = first_seed + k;
    if (auto st = (*reset_env)->Reset(seed); !st.ok()) return fail(st);
    auto expert = sim::ScriptedExpert::Create(*reset_spec, seed);
    if (!expert.ok()) return fail(expert.status());
    auto ep = sim::RunExpertEpisode(**reset_env, **expert);
    if (!ep.ok()) return fail(ep.status());
    if (!ep->success) {
      std::printf("seed %3llu: reset failed\n", static_cast<unsigned long long>(seed));
      continue;
    }
    ++resets;
    const Pose X_WE = (*reset_env)->EefPose_W();
    if (auto st = (*task_env)->Reset(seed); !st.ok()) return fail(st);
    if (home != 2) {
      if (auto st = (*task_env)->SetFlatState((*reset_env)->GetFlatState()); !st.ok()) return fail(st);
    }
    if (home == 1) {
      if (auto st = (*task_env)->HomeArm(seed); !st.ok()) return fail(st);
    }
    const Pose X_WP = (*task_env)->ObjectPose_W(task->subtasks.empty() ? "" : task->subtasks[0].object);
    policy::PolicyRunner runner(policy->get(), task_id, "", 10);  // replanned every 10 steps, as the loop does
    bool success = false;
    int t = 0;
    for (; t < horizon && !success; ++t) {
      auto a = runner.Act((*task_env)->Observe(false));
      if (!a.ok()) return fail(a.status());
      auto r = (*task_env)->Step(*a);
      if (!r.ok()) return fail(r.status());
      success = r->success;
    }
    tasks += success;
    std::printf("seed %3llu: reset in %d steps, hand %.2f m up, object at (%.3f %.3f) tilt %.0f deg; task %s after %d steps\n",
                static_cast<unsigned long long>(seed), ep->steps, X_WE.p.z() - sim::kTableTop_m, X_WP.p.x(), X_WP.p.y(),
                sim::AxisTiltFromVertical_rad(X_WP) * 180 / M_PI, success ? "succeeded" : "failed", t);
  }
  const Interval ci = WilsonInterval(tasks, resets);
  std::printf("task after %d successful resets of %d: %d succeeded, %.1f%% [%.1f, %.1f]\n", resets, n, tasks,
              resets ? 100.0 * tasks / resets : 0.0, 100 * ci.lo, 100 * ci.hi);
  return 0;
}
