// `flare pipeline --task T --out DIR`: FLARE end to end for one task, from its 10 source demos to
// the closed loop, by running the stage subcommands in order on files under DIR:
//   source          flare demos          the task's source demos            DIR/source.hdf5
//   retry-data      flare augment        perturbation & bridging to N       DIR/retry.hdf5
//   retry-adapter   flare train          the task adapter on the backbone   DIR/model/adapters/T
//                                        (with --replay_data, on those demos too)
//   mine            flare mine           rollouts kept, failures analysed   DIR/mine
//   assets          flare reset-assets   failure assets per reset skill     DIR/reset/assets
//   reset-demos     flare reset-demos    scripted reset demos per skill     DIR/reset_src_S.hdf5
//   reset-data      flare augment        the reset demos augmented to N     DIR/reset_S.hdf5
//   reset-adapters  flare train          one reset adapter per skill        DIR/model/adapters/T_reset_S
//   skill-eval      flare rollout        each skill in its own environment  DIR/logs/skill-eval.txt
//   closed-loop     flare eval           retry and the oracle monitor       DIR/eval
// A stage that finished writes DIR/stages/<name>.json (command lines, exit codes, seconds); a later
// run skips it, so an interrupted pipeline continues where it stopped and `--from NAME` (or deleting
// that file) re-runs a stage and everything after it; `--until NAME` stops after that stage.
// DIR/pipeline.json sums up the run.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "cli/cli.h"
#include "core/common/clock.h"
#include "core/common/file_io.h"
#include "core/sim/failure_asset.h"
#include "core/sim/task_spec.h"
#include "nlohmann/json.hpp"

namespace flare::cli {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr const char* kStages[] = {"source",    "retry-data",     "retry-adapter", "mine",       "assets",
                                   "reset-demos", "reset-data",   "reset-adapters", "skill-eval", "closed-loop"};
constexpr int kNumStages = sizeof(kStages) / sizeof(kStages[0]);
// Relative cost of each stage at the default sizes (tens of seconds in the stack_three_d0 run of
// docs/reset.md): the progress bar's shares, and the ETA's extrapolation from the stages run so far.
constexpr double kStageWeight[] = {0.4, 43, 33, 27, 0.5, 0.6, 25, 16, 6, 9};

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare pipeline: %s\n", s.ToString().c_str());
  return 1;
}

std::string Clock(double s) {
  const int t = static_cast<int>(s + 0.5);
  return t >= 3600 ? absl::StrFormat("%dh%02dm", t / 3600, t / 60 % 60) : absl::StrFormat("%dm%02ds", t / 60, t % 60);
}

// Runs one subcommand in-process with its standard output going to `log` as well as the terminal.
int RunSubcommand(const std::vector<std::string>& argv, const std::string& log) {
  CommandFn fn = argv[0] == "demos" ? &RunDemos : nullptr;  // main.cc's own commands are not in the table
  for (const Command& c : CommandTable())
    if (c.name == argv[0]) fn = c.fn;
  if (fn == nullptr) {
    std::fprintf(stderr, "flare pipeline: this build has no `flare %s`\n", argv[0].c_str());
    return 2;
  }
  std::fflush(stdout);
  const int saved = dup(STDOUT_FILENO);
  const int fd = open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (saved < 0 || fd < 0) {
    std::fprintf(stderr, "flare pipeline: cannot open %s\n", log.c_str());
    if (saved >= 0) close(saved);
    if (fd >= 0) close(fd);
    return 2;
  }
  const auto start = fs::file_size(log);
  dup2(fd, STDOUT_FILENO);
  close(fd);
  const int rc = fn(std::vector<std::string>(argv.begin() + 1, argv.end()));
  std::fflush(stdout);
  dup2(saved, STDOUT_FILENO);
  close(saved);
  std::ifstream in(log);
  in.seekg(static_cast<std::streamoff>(start));
  std::stringstream text;
  text << in.rdbuf();
  std::fputs(text.str().c_str(), stdout);
  std::fflush(stdout);
  return rc;
}

struct Pipeline {
  std::string task, out, backbone, source;
  sim::TaskSpec spec;
  std::vector<const sim::ResetSkill*> skills;  // the task's reset skills, filtered by --skills
  int n_source = 10, n_aug = 500, steps = 6000, batch = 256, mine = 200, reset_demos = 20;
  int synthetic = 30;  // synthetic failures for a skill mining gave no asset (0: none)
  int trials = 50, skill_trials = 50, workers = 1;
  std::string lr = "1e-3", perturb_prob = "1", lr_schedule = "cosine";
  int from = 0;
  int until = kNumStages - 1;  // the last stage to run
  bool own_action_norm = false;
  bool held_object_tracking = false;  // the retry data's insertion follows the held object (coffee's recipe)
  // Demos the task adapter trains on beside the retry data, comma-separated (for example the
  // backbone's own demos of the task, so the adapter keeps what the backbone does well; empty: none).
  std::string replay_data;
  // done_weight: stages finished, run now or earlier (the bar); ran_weight and ran_seconds: those
  // run by this invocation (the ETA's rate).
  double t0 = 0, done_weight = 0, ran_weight = 0, ran_seconds = 0, total_weight = 0;
  json summary = json::array();

  std::string P(const std::string& rel) const { return (fs::path(out) / rel).string(); }
  std::string Adapter(const sim::ResetSkill& s) const { return absl::StrCat(task, "_reset_", s.object); }

  // The skills that have failure assets (after the assets stage).
  std::vector<const sim::ResetSkill*> SkillsWithAssets() const {
    std::vector<const sim::ResetSkill*> v;
    for (const auto* s : skills) {
      auto a = sim::ReadFailureAssetDir(P("reset/assets"), task, s->object);
      if (a.ok() && !a->empty()) v.push_back(s);
    }
    return v;
  }

  std::vector<std::vector<std::string>> Commands(int stage) const {
    const std::string w = std::to_string(workers);
    auto train = [&](const std::string& data, const std::string& adapter) {
      return std::vector<std::string>{"train", "--data", data, "--backbone", P("model"), "--adapter", adapter, "--out",
                                      P("model/adapters/" + adapter), "--steps", std::to_string(steps), "--batch",
                                      std::to_string(batch), "--lr", lr, "--lr_schedule", lr_schedule};
    };
    switch (stage) {
      case 0:
        return {{"demos", "--task", task, "--n", std::to_string(n_source), "--out", P("source.hdf5"), "--workers", w,
                 "--overwrite"}};
      case 1: {
        std::vector<std::string> c = {"augment", "--src", source, "--out", P("retry.hdf5"), "--n", std::to_string(n_aug),
                                      "--seed", "1", "--workers", w, "--perturb-prob", perturb_prob, "--overwrite"};
        if (held_object_tracking) c.push_back("--held-object-tracking");
        return {c};
      }
      case 2: {
        auto c = train(replay_data.empty() ? P("retry.hdf5") : P("retry.hdf5") + "," + replay_data, task);
        c.push_back("--no_resume");
        return {c};
      }
      case 3:
        return {{"mine", "--task", task, "--model", P("model"), "--adapter", task, "--n", std::to_string(mine), "--out",
                 P("mine"), "--workers", w}};
      case 4:
        return {{"reset-assets", "--task", task, "--from", P("mine"), "--out", P("reset")}};
      case 5: {
        std::vector<std::vector<std::string>> v;
        for (const auto* s : SkillsWithAssets())
          v.push_back({"reset-demos", "--task", task, "--skill", s->object, "--assets", P("reset/assets"), "--n",
                       std::to_string(reset_demos), "--out", P("reset_src_" + s->object + ".hdf5"), "--overwrite"});
        return v;
      }
      case 6: {
        std::vector<std::vector<std::string>> v;
        for (const auto* s : SkillsWithAssets())
          v.push_back({"augment", "--src", P("reset_src_" + s->object + ".hdf5"), "--out",
                       P("reset_" + s->object + ".hdf5"), "--n", std::to_string(n_aug), "--seed", "1", "--workers", w,
                       "--overwrite"});
        return v;
      }
      case 7: {
        std::vector<std::vector<std::string>> v;
        for (const auto* s : SkillsWithAssets()) {
          auto c = train(P("reset_" + s->object + ".hdf5"), Adapter(*s));
          for (const std::string& a : {std::string("--reset_object"), s->object, std::string("--instruction"),
                                       s->instruction, std::string("--no_resume")})
            c.push_back(a);
          // Optional: train and decode the skill with its own action statistics (no better on
          // stack_three_d0/cubeC, better on the coffee lid; docs/policy.md).
          if (own_action_norm) c.push_back("--own_action_norm");
          v.push_back(c);
        }
        return v;
      }
      case 8: {
        std::vector<std::vector<std::string>> v;
        for (const auto* s : SkillsWithAssets())
          v.push_back({"rollout", "--task", task, "--reset_skill", s->object, "--assets", P("reset/assets"), "--model",
                       P("model"), "--adapter", Adapter(*s), "--n", std::to_string(skill_trials), "--workers", w});
        return v;
      }
      default: {
        // The oracle needs the task's reset adapters; a task that has skills but got none measures retry alone.
        const bool oracle = skills.empty() || !SkillsWithAssets().empty();
        return {{"eval", "--models", P("model"), "--tasks", task, "--methods", oracle ? "retry,oracle" : "retry", "--trials",
                 std::to_string(trials), "--concurrency", std::to_string(std::max(1, workers)), "--out", P("eval")}};
      }
    }
  }

  void Header(int stage, const std::string& what) {
    const double el = NowS() - t0;
    // Before any stage has run here the ETA is unknown; after, the seconds per unit of weight so far.
    const double eta = ran_weight > 0 ? ran_seconds / ran_weight * (total_weight - done_weight) : -1;
    const int width = 30, filled = static_cast<int>(width * done_weight / total_weight);
    std::fprintf(stderr, "\npipeline %s [%s%s] stage %d/%d %s: %s  elapsed %s  ETA %s\n", task.c_str(),
                 std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), stage + 1, kNumStages,
                 kStages[stage], what.c_str(), Clock(el).c_str(), eta < 0 ? "?" : Clock(eta).c_str());
  }

  // The assets stage: mined failures first; a skill that mining gave no asset for gets synthetic
  // failures (fault-injected expert rollouts), said so in the log and the summary.
  int RunAssets(const std::vector<std::string>& from_mined, const std::string& log, json* rec) {
    (*rec)["commands"].push_back(absl::StrJoin(from_mined, " "));
    const int rc = RunSubcommand(from_mined, log);
    if (rc != 0 && rc != 3) return rc;
    json mined_n = json::object(), synthetic_n = json::object();
    for (const auto* s : skills) {
      auto a = sim::ReadFailureAssetDir(P("reset/assets"), task, s->object);
      const size_t n = a.ok() ? a->size() : 0;
      mined_n[s->object] = n;
      if (n > 0 || synthetic <= 0) continue;
      std::printf("pipeline: mining gave no failure asset for skill %s; using %d synthetic failures (fault-injected "
                  "expert rollouts)\n", s->object.c_str(), synthetic);
      const std::vector<std::string> c = {"reset-assets", "--task", task, "--synthetic", std::to_string(synthetic),
                                          "--skill", s->object, "--out", P("reset")};
      (*rec)["commands"].push_back(absl::StrJoin(c, " "));
      const int r = RunSubcommand(c, log);
      if (r != 0 && r != 3) return r;
      auto b = sim::ReadFailureAssetDir(P("reset/assets"), task, s->object);
      synthetic_n[s->object] = b.ok() ? b->size() : 0;
    }
    (*rec)["mined_assets"] = mined_n;
    (*rec)["synthetic_assets"] = synthetic_n;
    return SkillsWithAssets().empty() ? 3 : 0;
  }

  int Run() {
    t0 = NowS();
    for (int i = 0; i <= until; ++i) total_weight += kStageWeight[i];
    fs::create_directories(P("stages"));
    fs::create_directories(P("logs"));
    for (int i = 0; i < kNumStages; ++i) {
      const std::string marker = P(absl::StrCat("stages/", kStages[i], ".json"));
      if (i >= from) fs::remove(marker);
    }
    // The backbone, copied once: the pipeline's adapters live beside it, the shipped model untouched.
    if (!fs::exists(P("model/policy_config.json"))) {
      fs::create_directories(P("model/adapters"));
      for (const char* f : {"policy_config.json", "model.safetensors", "training_log.json"}) {
        std::error_code ec;
        if (fs::exists(fs::path(backbone) / f)) fs::copy_file(fs::path(backbone) / f, P(std::string("model/") + f), ec);
        if (ec) return Fail(absl::InternalError(absl::StrCat("cannot copy the backbone's ", f, ": ", ec.message())));
      }
    }
    int final_rc = 0;
    for (int i = 0; i <= until; ++i) {
      const std::string marker = P(absl::StrCat("stages/", kStages[i], ".json"));
      if (i == 0 && !source.empty() && source != P("source.hdf5")) {
        Header(i, absl::StrCat("given (--src ", source, ")"));
        done_weight += kStageWeight[i];
        continue;
      }
      if (fs::exists(marker)) {
        Header(i, "done earlier (" + marker + ")");
        std::ifstream m(marker);
        summary.push_back(json::parse(m, nullptr, false));
        done_weight += kStageWeight[i];
        continue;
      }
      const auto commands = Commands(i);
      if (commands.empty()) {
        Header(i, "nothing to do (no reset skill with failure assets)");
        done_weight += kStageWeight[i];
        continue;
      }
      Header(i, absl::StrCat(commands.size(), " command", commands.size() > 1 ? "s" : ""));
      const double ts = NowS();
      json rec = {{"stage", kStages[i]}, {"commands", json::array()}};
      int rc = 0;
      const std::string log = P(absl::StrCat("logs/", kStages[i], ".txt"));
      if (i == 4) {  // the assets stage: one command, then synthetic failures where mining found none
        rc = RunAssets(commands[0], log, &rec);
      } else {
        for (const auto& c : commands) {
          rec["commands"].push_back(absl::StrJoin(c, " "));
          rc = RunSubcommand(c, log);
          if (rc != 0) break;
        }
      }
      const double secs = NowS() - ts;
      rec["exit_code"] = rc;
      rec["seconds"] = secs;
      rec["log"] = log;
      summary.push_back(rec);
      if (rc != 0) {
        std::fprintf(stderr, "pipeline %s: stage %s failed (exit %d) after %s; its output is in %s\n", task.c_str(),
                     kStages[i], rc, Clock(secs).c_str(), log.c_str());
        final_rc = 1;
        break;
      }
      if (auto s = WriteFileAtomically(marker, rec.dump(1) + "\n"); !s.ok()) return Fail(s);
      done_weight += kStageWeight[i];
      ran_weight += kStageWeight[i];
      ran_seconds += secs;
    }
    const json all = {{"task", task}, {"out", out}, {"backbone", backbone}, {"seconds", NowS() - t0},
                      {"stages", summary}, {"complete", final_rc == 0}, {"until", kStages[until]}};
    if (auto s = WriteFileAtomically(P("pipeline.json"), all.dump(1) + "\n"); !s.ok()) return Fail(s);
    std::fprintf(stderr, "\npipeline %s: %s in %s; stage times in %s\n", task.c_str(),
                 final_rc != 0 ? "stopped" : until + 1 < kNumStages ? "stages done up to --until" : "all stages done", Clock(NowS() - t0).c_str(), P("pipeline.json").c_str());
    for (const json& r : summary) {
      if (r.is_object() && r.contains("seconds"))
        std::printf("  %-15s %8.1f s\n", r["stage"].get<std::string>().c_str(), r["seconds"].get<double>());
    }
    return final_rc;
  }
};

int RunPipeline(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv,
                        {"task", "out", "backbone", "src", "n_source", "n", "steps", "batch", "lr", "lr_schedule",
                         "perturb_prob", "mine", "reset_demos", "synthetic", "trials", "skill_trials", "workers",
                         "from", "until", "skills", "replay_data"},
                        {"own_action_norm", "held_object_tracking"});
  if (!args.ok()) return Fail(args.status());
  if (!args->Has("task") || !args->Has("out")) {
    return Fail(absl::InvalidArgumentError("pipeline needs --task T --out DIR"));
  }
  Pipeline p;
  p.task = args->Get("task");
  p.out = args->Get("out");
  p.backbone = args->Get("backbone", "models/vla_lowdim");
  p.source = args->Get("src", p.P("source.hdf5"));
  p.lr = args->Get("lr", p.lr);
  p.lr_schedule = args->Get("lr_schedule", p.lr_schedule);
  p.perturb_prob = args->Get("perturb_prob", p.perturb_prob);
  p.own_action_norm = args->Has("own_action_norm");
  p.held_object_tracking = args->Has("held_object_tracking");
  struct IntOpt {
    const char* key;
    int* out;
    int min;
  };
  for (IntOpt io : {IntOpt{"n_source", &p.n_source, 1}, IntOpt{"n", &p.n_aug, 1}, IntOpt{"steps", &p.steps, 1},
                    IntOpt{"batch", &p.batch, 1}, IntOpt{"mine", &p.mine, 1}, IntOpt{"reset_demos", &p.reset_demos, 1},
                    IntOpt{"synthetic", &p.synthetic, 0}, IntOpt{"trials", &p.trials, 1},
                    IntOpt{"skill_trials", &p.skill_trials, 1}, IntOpt{"workers", &p.workers, 1}}) {
    auto v = args->GetInt(io.key, *io.out);
    if (!v.ok()) return Fail(v.status());
    if (*v < io.min) return Fail(absl::InvalidArgumentError(absl::StrCat("--", io.key, " must be >= ", io.min, ", got ", *v)));
    *io.out = *v;
  }
  // A stage name to its index; -1 (with the error written) for a name that is none.
  auto stage_of = [](const std::string& flag, const std::string& name) {
    for (int i = 0; i < kNumStages; ++i)
      if (name == kStages[i]) return i;
    Fail(absl::InvalidArgumentError(absl::StrCat("--", flag, ": no stage '", name, "' (stages: ",
                                                 absl::StrJoin(std::begin(kStages), std::end(kStages), ", "), ")")));
    return -1;
  };
  p.from = kNumStages;  // nothing forced: finished stages are skipped
  if (args->Has("from") && (p.from = stage_of("from", args->Get("from"))) < 0) return 1;
  p.until = kNumStages - 1;
  if (args->Has("until") && (p.until = stage_of("until", args->Get("until"))) < 0) return 1;
  if (!fs::exists(fs::path(p.backbone) / "policy_config.json")) {
    return Fail(absl::NotFoundError(absl::StrCat("no backbone at ", p.backbone, " (policy_config.json missing)")));
  }
  if (args->Has("src") && !fs::exists(p.source)) return Fail(absl::NotFoundError(absl::StrCat("--src ", p.source, ": no such file")));
  for (absl::string_view r : absl::StrSplit(args->Get("replay_data"), ',', absl::SkipEmpty())) {
    if (!fs::exists(std::string(r))) return Fail(absl::NotFoundError(absl::StrCat("--replay_data ", r, ": no such file")));
    absl::StrAppend(&p.replay_data, p.replay_data.empty() ? "" : ",", r);
  }
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), p.task);
  if (!spec.ok()) return Fail(spec.status());
  p.spec = *std::move(spec);
  const std::vector<std::string> wanted = absl::StrSplit(args->Get("skills"), ',', absl::SkipEmpty());
  for (const std::string& w : wanted) {
    if (sim::FindResetSkill(p.spec, w) == nullptr) {
      return Fail(absl::InvalidArgumentError(absl::StrCat("--skills: ", p.task, " has no reset skill '", w, "'")));
    }
  }
  for (const auto& s : p.spec.reset_skills) {
    if (wanted.empty() || std::find(wanted.begin(), wanted.end(), s.object) != wanted.end()) p.skills.push_back(&s);
  }
  std::error_code ec;
  fs::create_directories(p.out, ec);
  if (ec) return Fail(absl::InternalError(absl::StrCat("cannot create ", p.out, ": ", ec.message())));
  return p.Run();
}

const CommandRegistrar kReg(
    "pipeline",
    "pipeline --task T --out DIR [--backbone models/vla_lowdim] [--src SRC.hdf5] [--n 500] [--steps 6000]\n"
    "          [--mine 200] [--reset_demos 20] [--synthetic 30] [--trials 50] [--skill_trials 50] [--workers W]\n"
    "          [--perturb_prob P] [--held_object_tracking] [--skills S1,S2] [--own_action_norm] [--from STAGE]\n"
    "          [--until STAGE] [--replay_data A.hdf5[,B.hdf5]]\n"
    "          FLARE end to end from the task's source demos: retry data and adapter, failure mining,\n"
    "          assets, reset demos, reset data and adapters, each skill alone, the closed loop",
    &RunPipeline);

}  // namespace
}  // namespace flare::cli
