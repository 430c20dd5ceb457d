// Developer tool: runs a few augmentation attempts and prints, per attempt, how it ended and where
// the task's objects were at the end (to see why attempts fail). Not a test.
//   flare_augment_probe SRC.hdf5 ATTEMPTS [perturb 0/1] [noise] [seed] [held-object correction 0/1]
#include <cstdio>
#include <cstdlib>

#include "core/augment/generator.h"
#include "core/augment/source.h"
#include "core/sim/task_logic.h"

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s SRC.hdf5 ATTEMPTS [perturb 0/1] [noise] [seed] [held-object correction 0/1]\n", argv[0]);
    return 2;
  }
  auto src = flare::augment::LoadSource(argv[1], "", flare::sim::DefaultTaskConfigDir());
  if (!src.ok()) {
    std::fprintf(stderr, "%s\n", src.status().ToString().c_str());
    return 1;
  }
  flare::augment::AugmentOptions o;
  o.perturb = argc > 3 ? std::atoi(argv[3]) != 0 : true;
  o.action_noise = argc > 4 ? std::atof(argv[4]) : 0.05;
  const uint64_t seed = argc > 5 ? std::strtoull(argv[5], nullptr, 10) : 0;
  o.held_object_correction = argc > 6 && std::atoi(argv[6]) != 0;
  auto gen = flare::augment::Generator::Create(*src, o);
  if (!gen.ok()) {
    std::fprintf(stderr, "%s\n", gen.status().ToString().c_str());
    return 1;
  }
  const int n = std::atoi(argv[2]);
  int ok = 0;
  for (int i = 0; i < n; ++i) {
    auto r = (*gen)->Attempt(seed, i);
    if (!r.ok()) {
      std::fprintf(stderr, "%s\n", r.status().ToString().c_str());
      return 1;
    }
    ok += r->success;
    const auto& rec = r->record;
    std::printf("attempt %3d %-8s %-12s steps %4zu (pert %3d, bridge %3d, task %3d) src", i,
                r->success ? "success" : "FAIL", r->failure.c_str(), rec.actions.size(), r->perturbation_steps,
                r->bridging_steps, r->task_steps);
    for (int d : rec.src_demo_inds) std::printf(" %d", d);
    for (const auto& [sig, v] : rec.subtask_term_signals) {
      int first = -1;
      for (size_t t = 0; t < v.size(); ++t)
        if (v[t]) {
          first = static_cast<int>(t);
          break;
        }
      std::printf("  %s@%d end=%d", sig.c_str(), first, v.empty() ? -1 : v.back());
    }
    for (const auto& b : r->bridge_ends) {
      const flare::Pose &target = b.segment_start_W, &reached = b.reached_W;
      std::printf("  bridge err %.1f mm %.1f deg (target z %.3f)", 1000 * (target.p - reached.p).norm(),
                  flare::AngleBetween(target.q, reached.q) * 180 / M_PI, target.p.z());
    }
    if (src->spec.kind == flare::sim::TaskKind::kCoffee && !rec.object_poses_W.empty()) {
      const auto& pod = rec.object_poses_W.at("coffee_pod").back();
      const auto& mach = rec.object_poses_W.at("coffee_machine").back();
      const Eigen::Vector3d h = flare::sim::CoffeeHolderCenter_W(mach);
      std::printf("  pod-holder xy %.1f mm, pod z - holder z %.1f mm", 1000 * std::hypot(pod.p.x() - h.x(), pod.p.y() - h.y()),
                  1000 * (pod.p.z() - h.z()));
    }
    std::printf("\n");
  }
  std::printf("%d / %d succeeded\n", ok, n);
  return 0;
}
