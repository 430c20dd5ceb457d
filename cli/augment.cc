// flare augment: MimicGen-style generation with FLARE's perturbation & bridging (core/augment).
#include <algorithm>
#include <cstdio>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "cli/cli.h"
#include "core/augment/generator.h"
#include "core/augment/source.h"
#include "core/common/stats.h"
#include "core/sim/task_spec.h"

namespace flare::cli {
namespace {

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare augment: %s\n", s.ToString().c_str());
  return 1;
}

int RunAugment(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv,
                        {"src", "out", "n", "task", "max-rot-deg", "max-trans-m", "workers", "seed", "attempts",
                         "max-attempts", "noise", "perturb-prob", "drop-prob", "miss-prob", "push-prob"},
                        {"no-perturb", "images", "overwrite", "quiet", "held-object-correction", "held-object-tracking", "clean-labels"});
  if (!args.ok()) return Fail(args.status());
  if (!args->Has("src")) return Fail(absl::InvalidArgumentError("--src SRC.hdf5 is required"));
  const bool count_only = args->Has("attempts");
  if (!args->Has("out") && !count_only) {
    return Fail(absl::InvalidArgumentError("--out OUT.hdf5 is required (or --attempts K to measure only)"));
  }
  auto n = args->GetInt("n", count_only ? 0 : 500);
  auto rot = args->GetDouble("max-rot-deg", 45.0);
  auto trans = args->GetDouble("max-trans-m", 0.5);
  auto workers = args->GetInt("workers", std::max(1u, std::thread::hardware_concurrency()));
  auto seed = args->GetInt("seed", 0);
  auto attempts = args->GetInt("attempts", 0);
  auto max_attempts = args->GetInt("max-attempts", 0);
  auto noise = args->GetDouble("noise", 0.05);
  auto perturb_prob = args->GetDouble("perturb-prob", 1.0);
  auto drop_prob = args->GetDouble("drop-prob", 0.0);
  auto miss_prob = args->GetDouble("miss-prob", 0.0);
  auto push_prob = args->GetDouble("push-prob", 0.0);
  for (const absl::Status& s : {n.status(), rot.status(), trans.status(), workers.status(), seed.status(),
                                attempts.status(), max_attempts.status(), noise.status(), perturb_prob.status(), drop_prob.status(),
                                miss_prob.status(), push_prob.status()}) {
    if (!s.ok()) return Fail(s);
  }
  if (count_only && args->Has("n")) {
    return Fail(absl::InvalidArgumentError("--attempts K runs exactly K attempts; do not combine it with --n"));
  }
  if (!count_only && *n < 1) return Fail(absl::InvalidArgumentError(absl::StrCat("--n must be >= 1, got ", *n)));
  if (count_only && *attempts < 1) {
    return Fail(absl::InvalidArgumentError(absl::StrCat("--attempts must be >= 1, got ", *attempts)));
  }
  if (*max_attempts < 0) return Fail(absl::InvalidArgumentError("--max-attempts must be >= 0"));
  if (*seed < 0) return Fail(absl::InvalidArgumentError(absl::StrCat("--seed must be >= 0, got ", *seed)));

  augment::GenerateConfig cfg;
  cfg.out_path = args->Get("out");
  cfg.overwrite = args->Has("overwrite");
  cfg.num_demos = *n;
  cfg.max_attempts = count_only ? *attempts : *max_attempts;
  cfg.workers = *workers;
  cfg.seed = static_cast<uint64_t>(*seed);
  cfg.options.perturb = !args->Has("no-perturb");
  cfg.options.max_rot_deg = *rot;
  cfg.options.max_trans_m = *trans;
  cfg.options.action_noise = *noise;
  cfg.options.perturb_probability = *perturb_prob;
  cfg.options.drop_probability = *drop_prob;
  cfg.options.miss_probability = *miss_prob;
  cfg.options.push_probability = *push_prob;
  cfg.options.images = args->Has("images");
  cfg.options.held_object_correction = args->Has("held-object-correction");
  cfg.options.held_object_tracking = args->Has("held-object-tracking");
  cfg.options.clean_action_labels = args->Has("clean-labels");
  if (auto s = augment::ValidateOptions(cfg.options); !s.ok()) return Fail(s);

  auto source = augment::LoadSource(args->Get("src"), args->Get("task"), sim::DefaultTaskConfigDir());
  if (!source.ok()) return Fail(source.status());

  const std::string label = absl::StrCat("augment ", source->spec.id);
  Progress progress(label, count_only ? *attempts : *n);
  const bool quiet = args->Has("quiet");
  auto summary = augment::Generate(*source, cfg, [&](int64_t a, int64_t s) {
    if (quiet) return;
    progress.Update(static_cast<int>(count_only ? a : s),
                    absl::StrFormat("attempts %d, successes %d (%.0f%%)", a, s, 100.0 * s / std::max<int64_t>(1, a)));
  });
  if (!quiet) progress.Finish();
  if (!summary.ok()) return Fail(summary.status());
  const Interval ci = WilsonInterval(static_cast<int>(summary->successes), static_cast<int>(summary->attempts));
  std::string failures;
  for (const auto& [why, count] : summary->failures) failures += absl::StrCat(failures.empty() ? "" : ", ", why, " ", count);
  std::printf(
      "task %s: %lld attempts, %lld successes, generation efficiency %.1f%% (Wilson 95%% [%.1f, %.1f]); "
      "perturbation %s (r %.0f deg, t %.2f m)%s; %d workers, %.1f s, %.1f validated demos/min, %.0f steps/s%s%s\n",
      source->spec.id.c_str(), static_cast<long long>(summary->attempts), static_cast<long long>(summary->successes),
      100.0 * summary->efficiency(), 100 * ci.lo, 100 * ci.hi, cfg.options.perturb ? "on" : "off",
      cfg.options.max_rot_deg, cfg.options.max_trans_m,
      absl::StrCat(cfg.options.held_object_tracking       ? ", held-object tracking"
                   : cfg.options.held_object_correction ? ", held-object correction"
                                                        : "",
                   cfg.options.clean_action_labels ? ", clean action labels" : "",
                   cfg.options.perturb && cfg.options.perturb_probability < 1
                       ? absl::StrFormat(", perturbation at %.0f%% of junctions", 100 * cfg.options.perturb_probability)
                       : "",
                   cfg.options.drop_probability > 0
                       ? absl::StrFormat(", drop and re-grasp at %.0f%% of held junctions (%lld kept demos have one)",
                                         100 * cfg.options.drop_probability,
                                         static_cast<long long>(summary->drops_kept))
                       : "",
                   cfg.options.miss_probability > 0
                       ? absl::StrFormat(", missed grasps at %.0f%% of grasps (%lld kept demos have one)",
                                         100 * cfg.options.miss_probability,
                                         static_cast<long long>(summary->misses_kept))
                       : "",
                   cfg.options.push_probability > 0
                       ? absl::StrFormat(", mid-segment pushes in %.0f%% of segments (%lld in the kept demos)",
                                         100 * cfg.options.push_probability,
                                         static_cast<long long>(summary->pushes_kept))
                       : "")
          .c_str(),
      cfg.workers, summary->wall_s,
      60.0 * summary->successes / std::max(1e-9, summary->wall_s), summary->steps / std::max(1e-9, summary->wall_s),
      cfg.out_path.empty() ? "" : ", written to ", cfg.out_path.c_str());
  if (!failures.empty()) std::printf("failed attempts: %s\n", failures.c_str());
  return 0;
}

const CommandRegistrar kReg(
    "augment",
    "augment --src SRC.hdf5 --out OUT.hdf5 [--n 500] [--max-rot-deg 45] [--max-trans-m 0.5] [--no-perturb]\n"
    "          [--workers N] [--seed S] [--images] [--overwrite] [--task T] [--attempts K] [--max-attempts M]\n"
    "          [--held-object-correction] [--held-object-tracking] [--clean-labels] [--perturb-prob P] [--drop-prob P] [--miss-prob P] [--push-prob P]\n"
    "          generate validated demos from MimicGen-format source demos (perturbation & bridging)",
    &RunAugment);

}  // namespace
}  // namespace flare::cli
