// `flare reset-assets`: reset pipeline stage 3 (failure assets from mined or synthetic failures).
// `flare reset-demos`:  stages 4-5 (failure scenes and the skill's scripted reset demos, ready
//                       for `flare augment`), or with --attempts K the expert's success alone.
#include <cstdio>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "cli/cli.h"
#include "core/common/clock.h"
#include "core/common/stats.h"
#include "core/reset/demos.h"
#include "core/reset/mining.h"
#include "core/sim/task_spec.h"

namespace flare::cli {
namespace {

namespace fs = std::filesystem;

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare: %s\n", s.ToString().c_str());
  return 1;
}

int RunResetAssets(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"task", "from", "synthetic", "out", "skill", "seed", "config_dir"}, {});
  if (!args.ok()) return Fail(args.status());
  if (!args->Has("task") || !args->Has("out")) {
    return Fail(absl::InvalidArgumentError("reset-assets needs --task T --out DIR and --from DIR or --synthetic N"));
  }
  if (args->Has("from") == args->Has("synthetic")) {
    return Fail(absl::InvalidArgumentError("give exactly one of --from DIR (mined failures) and --synthetic N"));
  }
  auto spec = sim::LoadTaskSpec(args->Get("config_dir", sim::DefaultTaskConfigDir()), args->Get("task"));
  if (!spec.ok()) return Fail(spec.status());
  const std::string skill = args->Get("skill");
  if (!skill.empty() && sim::FindResetSkill(*spec, skill) == nullptr) {
    return Fail(sim::MakeResetTaskSpec(*spec, skill, {}).status());
  }
  const double t0 = NowS();
  std::vector<reset::MinedFailure> failures;
  if (args->Has("synthetic")) {
    auto n = args->GetInt("synthetic", 10);
    auto seed = args->GetInt("seed", 0);
    if (!n.ok() || !seed.ok()) return Fail(!n.ok() ? n.status() : seed.status());
    if (*n < 1) return Fail(absl::InvalidArgumentError(absl::StrCat("--synthetic must be >= 1, got ", *n)));
    reset::SyntheticOptions so;
    so.episodes_per_skill = *n;
    so.seed = static_cast<uint64_t>(*seed);
    so.skill_filter = skill;
    const std::string mined_dir = (fs::path(args->Get("out")) / "mined").string();
    auto f = reset::MakeSyntheticFailures(*spec, so, mined_dir);
    if (!f.ok()) return Fail(f.status());
    failures = *std::move(f);
    std::printf("synthetic failures: %zu kept from %d fault rollouts per skill (%s/failures.jsonl), %.1f s\n",
                failures.size(), *n, mined_dir.c_str(), NowS() - t0);
  } else {
    auto f = reset::ReadMinedFailures((fs::path(args->Get("from")) / "failures.jsonl").string(), *spec);
    if (!f.ok()) return Fail(f.status());
    failures = *std::move(f);
  }
  const double t1 = NowS();
  auto sum = reset::ExtractAssets(*spec, failures, (fs::path(args->Get("out")) / "assets").string(), skill);
  if (!sum.ok()) return Fail(sum.status());
  std::printf("failure assets of %s in %s/assets (%.2f s):\n", spec->id.c_str(), args->Get("out").c_str(), NowS() - t1);
  for (const auto& [s, n] : sum->assets_per_skill) std::printf("  %-20s %d\n", s.c_str(), n);
  for (const auto& [why, n] : sum->skipped) std::printf("  skipped: %s (%d)\n", why.c_str(), n);
  return sum->files.empty() ? 3 : 0;
}

int RunResetDemos(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"task", "skill", "assets", "n", "out", "seed", "max_attempts", "attempts", "config_dir",
                               "max_assets", "from_failures"},
                        {"overwrite", "images"});
  if (!args.ok()) return Fail(args.status());
  if (!args->Has("task") || !args->Has("skill") || !args->Has("assets")) {
    return Fail(absl::InvalidArgumentError("reset-demos needs --task T --skill S --assets DIR"));
  }
  const bool measure = args->Has("attempts");
  if (!measure && !args->Has("out")) return Fail(absl::InvalidArgumentError("--out F.hdf5 is required (or --attempts K)"));
  auto spec = sim::LoadTaskSpec(args->Get("config_dir", sim::DefaultTaskConfigDir()), args->Get("task"));
  if (!spec.ok()) return Fail(spec.status());
  auto assets = sim::ReadFailureAssetDir(args->Get("assets"), spec->id, args->Get("skill"));
  if (!assets.ok()) return Fail(assets.status());
  if (assets->empty()) {
    return Fail(absl::NotFoundError(absl::StrCat("no failure assets of ", spec->id, " / ", args->Get("skill"), " in ",
                                                 args->Get("assets"), " (run `flare reset-assets` first)")));
  }
  auto max_assets = args->GetInt("max_assets", 40);
  if (!max_assets.ok()) return Fail(max_assets.status());
  // The assets travel in the dataset's env_kwargs, the first --max_assets by file name (a
  // variable-length string attribute, kept in the file's heap: 40 standing-pod assets are 87 KB).
  if (static_cast<int>(assets->size()) > *max_assets) assets->resize(*max_assets);
  const size_t n_assets = assets->size();
  auto reset_spec = sim::MakeResetTaskSpec(*spec, args->Get("skill"), *std::move(assets));
  if (!reset_spec.ok()) return Fail(reset_spec.status());
  auto n = args->GetInt("n", 20);
  auto seed = args->GetInt("seed", 0);
  auto max_attempts = args->GetInt("max_attempts", 0);
  auto attempts = args->GetInt("attempts", 0);
  for (const auto& s : {n.status(), seed.status(), max_attempts.status(), attempts.status()})
    if (!s.ok()) return Fail(s);
  reset::DemoOptions o;
  o.num_demos = measure ? 0 : *n;
  o.max_attempts = measure ? *attempts : *max_attempts;
  o.seed = static_cast<uint64_t>(*seed);
  o.out_path = measure ? "" : args->Get("out");
  o.overwrite = args->Has("overwrite");
  o.images = args->Has("images");
  if (args->Has("from_failures")) {
    // Start from the mined failures' exact states (the skill's own, arm included), not new scenes.
    auto mined = reset::ReadMinedFailures(args->Get("from_failures") + "/failures.jsonl", *spec);
    if (!mined.ok()) return Fail(mined.status());
    auto states = reset::FailureStates(*mined, args->Get("skill"));
    if (!states.ok()) return Fail(states.status());
    if (states->empty()) {
      return Fail(absl::NotFoundError(absl::StrCat("no reset failures of ", args->Get("skill"), " in ",
                                                   args->Get("from_failures"), "/failures.jsonl")));
    }
    o.start_states = *std::move(states);
    std::printf("starting from %zu mined failure states, each settled with the arm held\n", o.start_states.size());
  }
  // Demos written against the goal (attempts when only measuring).
  Progress progress(absl::StrCat("reset demos ", reset_spec->reset_skill), measure ? *attempts : *n);
  o.on_attempt = [&](const reset::DemoStats& s) {
    progress.Update(measure ? s.attempts : s.written,
                    absl::StrCat("attempts ", s.attempts, ", expert successes ", s.successes));
  };
  auto stats = reset::RecordResetDemos(*reset_spec, o);
  progress.Finish();
  if (!stats.ok()) return Fail(stats.status());
  const Interval ci = WilsonInterval(stats->successes, stats->attempts);
  std::printf("reset skill %s of %s: %d successes in %d attempts on failure scenes from %zu assets (%d kept as demos, "
              "%d without a grasp), expert success %.1f%% (Wilson 95%% [%.1f, %.1f]); %.1f s, %.0f steps/s%s%s\n",
              reset_spec->reset_skill.c_str(), spec->id.c_str(), stats->successes, stats->attempts, n_assets,
              stats->written, stats->unsegmented,
              100.0 * stats->successes / std::max(1, stats->attempts), 100 * ci.lo, 100 * ci.hi, stats->wall_s,
              stats->steps / std::max(1e-9, stats->wall_s), o.out_path.empty() ? "" : ", written to ",
              o.out_path.c_str());
  if (!stats->failed_seeds.empty()) {
    std::vector<std::string> seeds;
    for (uint64_t s : stats->failed_seeds) seeds.push_back(std::to_string(s));
    std::printf("failed scene seeds: %s\n", absl::StrJoin(seeds, " ").c_str());
  }
  return 0;
}

const CommandRegistrar kAssets("reset-assets",
                               "reset-assets --task T (--from DIR | --synthetic N) --out DIR [--skill S] [--seed S]\n"
                               "          failure assets (stage 3) from mined failures (DIR/failures.jsonl) or from\n"
                               "          N fault-injected expert rollouts per skill; written to OUT/assets",
                               &RunResetAssets);
const CommandRegistrar kDemos("reset-demos",
                              "reset-demos --task T --skill S --assets DIR (--out F.hdf5 [--n 20] | --attempts K)\n"
                              "          [--seed S] [--max_attempts M] [--overwrite] [--images] [--from_failures MINE_DIR]\n"
                              "          scripted reset demos on new failure scenes (stages 4-5), a source for `flare augment`;\n"
                              "          with --from_failures, from the mined failures' exact states instead",
                              &RunResetDemos);

}  // namespace
}  // namespace flare::cli
