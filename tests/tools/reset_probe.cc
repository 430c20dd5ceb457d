// Developer tool for tuning the reset experts: runs one skill's expert on one failure scene and
// prints the phase, the hand and the skill object's pose every few steps.
//   flare_reset_probe TASK SKILL ASSET_DIR SEED [EVERY]
//   flare_reset_probe TASK SKILL ASSET_DIR SEED EVERY MINE_DIR   (the expert from every mined
//       failure state of the skill in MINE_DIR/failures.jsonl, arm included: one line each)
#include <cstdio>
#include <cstdlib>

#include "core/reset/mining.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/task_logic.h"

int main(int argc, char** argv) {
  using namespace flare;
  if (argc < 5) {
    std::fprintf(stderr, "usage: %s TASK SKILL ASSET_DIR SEED [EVERY]\n", argv[0]);
    return 2;
  }
  auto task = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), argv[1]);
  if (!task.ok()) return std::fprintf(stderr, "%s\n", task.status().ToString().c_str()), 1;
  auto assets = sim::ReadFailureAssetDir(argv[3], argv[1], argv[2]);
  if (!assets.ok()) return std::fprintf(stderr, "%s\n", assets.status().ToString().c_str()), 1;
  auto spec = sim::MakeResetTaskSpec(*task, argv[2], *assets);
  if (!spec.ok()) return std::fprintf(stderr, "%s\n", spec.status().ToString().c_str()), 1;
  auto env = sim::Env::Create(*spec);
  if (!env.ok()) return std::fprintf(stderr, "%s\n", env.status().ToString().c_str()), 1;
  const uint64_t seed = std::strtoull(argv[4], nullptr, 10);
  const int every = argc > 5 ? std::atoi(argv[5]) : 5;
  if (argc > 6) {
    auto mined = reset::ReadMinedFailures(std::string(argv[6]) + "/failures.jsonl", *task);
    if (!mined.ok()) return std::fprintf(stderr, "%s\n", mined.status().ToString().c_str()), 1;
    auto states = reset::FailureStates(*mined, argv[2]);
    if (!states.ok()) return std::fprintf(stderr, "%s\n", states.status().ToString().c_str()), 1;
    int successes = 0;
    for (size_t i = 0; i < states->size(); ++i) {
      if (auto s = (*env)->Reset(seed + i); !s.ok()) return std::fprintf(stderr, "%s\n", s.ToString().c_str()), 1;
      if (auto s = (*env)->SetFlatState((*states)[i]); !s.ok()) return std::fprintf(stderr, "%s\n", s.ToString().c_str()), 1;
      auto expert = sim::ScriptedExpert::Create(*spec, seed + i);
      if (!expert.ok()) return std::fprintf(stderr, "%s\n", expert.status().ToString().c_str()), 1;
      int t = 0;
      bool ok = false;
      for (; t < spec->horizon_steps && !ok; ++t) {
        auto r = (*env)->Step((*expert)->Act(**env));
        if (!r.ok()) return std::fprintf(stderr, "%s\n", r.status().ToString().c_str()), 1;
        ok = r->success;
      }
      successes += ok;
      std::printf("state %zu: %s after %d steps, phase %s, lid %.2f rad\n", i, ok ? "success" : "no success", t,
                  (*expert)->PhaseName().c_str(), (*env)->LidAngle_rad());
    }
    std::printf("%d of %zu mined failure states reset by the expert\n", successes, states->size());
    return 0;
  }
  if (auto s = (*env)->Reset(seed); !s.ok()) return std::fprintf(stderr, "%s\n", s.ToString().c_str()), 1;
  auto expert = sim::ScriptedExpert::Create(*spec, seed);
  if (!expert.ok()) return std::fprintf(stderr, "%s\n", expert.status().ToString().c_str()), 1;
  const std::string obj = spec->reset_skills.empty() ? "" : sim::FindResetSkill(*spec, argv[2])->error_group[0];
  for (int t = 0; t < spec->horizon_steps; ++t) {
    const Pose E = (*env)->EefPose_W(), O = (*env)->ObjectPose_W(obj);
    if (t % every == 0) {
      const Eigen::Vector3d hz = E.q * Eigen::Vector3d::UnitZ();
      std::printf("%3d %-18s E(%.3f %.3f %.3f) hz(%.2f %.2f %.2f) O(%.3f %.3f %.3f) tilt %.0f grasp %d lid %.2f\n", t,
                  (*expert)->PhaseName().c_str(), E.p.x(), E.p.y(), E.p.z(), hz.x(), hz.y(), hz.z(), O.p.x(), O.p.y(),
                  O.p.z(), sim::TiltFromUp_rad(O) * 180 / M_PI, (*env)->IsGrasping(obj), (*env)->LidAngle_rad());
    }
    auto r = (*env)->Step((*expert)->Act(**env));
    if (!r.ok()) return std::fprintf(stderr, "%s\n", r.status().ToString().c_str()), 1;
    if (r->success) {
      std::printf("success at step %d\n", t + 1);
      return 0;
    }
  }
  std::printf("no success\n");
  return 3;
}
