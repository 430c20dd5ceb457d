// `flare arbiter-labels`: simulated failure episodes with logged faults, for evaluating the arbiter.
// `flare arbiter-eval`: the paper's Table 5 measures for any backend on a labels file.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "cli/arbiter_flags.h"
#include "cli/cli.h"
#include "core/arbiter/backends.h"
#include "core/arbiter/episode_io.h"
#include "core/arbiter/media.h"
#include "core/arbiter/oracle.h"
#include "core/common/stats.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"

namespace flare::cli {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

int Error(const std::string& message) {
  std::fprintf(stderr, "flare: %s\n", message.c_str());
  return 2;
}

// The faults tried on each task kind, cycled over the episodes.
std::vector<sim::Fault> FaultsFor(sim::TaskKind kind) {
  using K = sim::FaultKind;
  switch (kind) {
    case sim::TaskKind::kCoffee:
      return {{K::kToppleObject, "coffee_pod", 0.1, 0}, {K::kPushArm, "", 0.08, 0}, {K::kDropObject, "", 0.1, 0}};
    case sim::TaskKind::kStackThree: return {{K::kToppleObject, "cubeC", 0.1, 0}, {K::kPushArm, "", 0.08, 0}};
    case sim::TaskKind::kThreading:
      return {{K::kToppleObject, "tripod", 0.1, 0}, {K::kDisplaceObject, "tripod", 0.08, 0}, {K::kPushArm, "", 0.08, 0}};
    case sim::TaskKind::kThreePieceAssembly:
      return {{K::kToppleObject, "piece_1", 0.1, 0}, {K::kToppleObject, "piece_2", 0.1, 0}, {K::kPushArm, "", 0.08, 0}};
    case sim::TaskKind::kStack: return {{K::kPushArm, "", 0.08, 0}, {K::kDropObject, "", 0.1, 0}};
  }
  return {};
}

// A model-style reply for a label, for the synthetic replay file (see docs/arbiter.md): it checks the
// parse, validation and scoring path, and is not an MLLM's answer.
std::vector<std::string> SyntheticReplies(const arbiter::Label& l, const std::vector<std::string>& objects, int index) {
  json j = {{"failure_reason", l.recovery_strategy == arbiter::RecoveryStrategy::kReset ? "object out of place" : "arm off course"},
            {"recovery_strategy", l.recovery_strategy == arbiter::RecoveryStrategy::kReset ? "reset" : "retry"},
            {"reset_object", l.reset_object.empty() ? json() : json(l.reset_object)},
            {"error_group", l.reset_object.empty() ? json::array() : json::array({l.reset_object})},
            {"failure_timestep", std::max(0, l.failure_timestep)},
            {"failure_description", "synthetic reply"},
            {"confidence", 0.8}};
  if (index % 4 == 3) j["failure_timestep"] = std::max(0, l.failure_timestep) + 25;  // outside a 10-step tolerance
  if (index % 7 == 5) {  // the wrong call
    if (l.recovery_strategy == arbiter::RecoveryStrategy::kReset) {
      j["recovery_strategy"] = "retry";
      j["reset_object"] = nullptr;
      j["error_group"] = json::array();
    } else if (!objects.empty()) {
      j["recovery_strategy"] = "reset";
      j["reset_object"] = objects[0];
      j["error_group"] = json::array({objects[0]});
    }
  }
  const std::string body = j.dump();
  switch (index % 5) {
    case 0: return {"```json\n" + body + "\n```"};
    case 1: return {"Looking at the frames step by step, here is my analysis.\n" + body};
    case 2: return {body + "\nThe key frame is the one where the failure becomes visible."};
    case 3: return {"```json\n" + body.substr(0, body.size() / 2), body};  // truncated, then the re-ask
    default: return {"{\"recovery_strategy\": \"maybe\", \"failure_timestep\": 1, \"confidence\": 0.5}", body};
  }
}

int RunArbiterLabels(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"task", "n", "out", "seed", "frame_every", "image_px", "config_dir"}, {"no_images"});
  if (!args.ok()) return Error(args.status().ToString());
  if (!args->Has("out")) return Error("arbiter-labels needs --out DIR");
  auto n = args->GetInt("n", 8);
  auto seed0 = args->GetInt("seed", 1000);
  auto frame_every = args->GetInt("frame_every", 2);
  auto image_px = args->GetInt("image_px", 84);
  if (!n.ok() || !seed0.ok() || !frame_every.ok() || !image_px.ok()) return Error("bad numeric option");
  if (*n < 1 || *frame_every < 1 || *image_px < 16) return Error("--n, --frame_every must be >= 1 and --image_px >= 16");
  const bool images = !args->Has("no_images");
  auto catalog = arbiter::TaskCatalog::Load(args->Get("config_dir"));
  if (!catalog.ok()) return Error(catalog.status().ToString());
  std::vector<std::string> tasks = absl::StrSplit(args->Get("task", "coffee_d0,three_piece_assembly_d0"), ',', absl::SkipEmpty());
  const fs::path out(args->Get("out"));
  fs::create_directories(out / "episodes");
  std::string labels_text, replay_text;
  int written = 0, skipped = 0, index = 0;
  for (const std::string& task : tasks) {
    auto entry = (*catalog)->Find(task);
    if (!entry.ok()) return Error(entry.status().ToString());
    const sim::TaskSpec& spec = (*entry)->spec;
    auto env = sim::Env::Create(spec);
    if (!env.ok()) return Error(env.status().ToString());
    const std::vector<sim::Fault> faults = FaultsFor(spec.kind);
    std::vector<std::string> objects;
    for (const auto& s : spec.reset_skills) objects.push_back(s.object);
    Progress progress("labels " + task, *n);
    for (int i = 0; i < *n; ++i) {
      const uint64_t seed = static_cast<uint64_t>(*seed0 + i);
      if (auto st = (*env)->Reset(seed); !st.ok()) return Error(st.ToString());
      auto expert = sim::ScriptedExpert::Create(spec, seed);
      if (!expert.ok()) return Error(expert.status().ToString());
      std::mt19937_64 rng(seed);
      sim::Fault fault = faults[i % faults.size()];
      fault.seed = seed;
      const int fault_step = 25 + static_cast<int>(rng() % 50);
      const int end_step = fault_step + 40;
      arbiter::Episode episode;
      episode.episode_id = absl::StrFormat("%s-%04d", task, i);
      episode.task.task_id = task;
      sim::Action hold{};
      bool fault_ok = true;
      for (int t = 0; t <= end_step; ++t) {
        if (t == fault_step) {
          fault_ok = (*env)->InjectFault(fault).ok();
          if (!fault_ok) break;
        }
        if (t % *frame_every == 0 || t == end_step) {
          arbiter::Frame f;
          f.step = t;
          f.time_s = (*env)->time_s();
          f.privileged = arbiter::SnapshotOf(**env);
          if (images) {
            auto im = (*env)->Render("agentview", *image_px, *image_px);
            if (!im.ok()) return Error(im.status().ToString());
            f.images.push_back({"agentview_image", *std::move(im), ""});
          }
          episode.frames.push_back(std::move(f));
        }
        if (t == end_step) break;
        // The expert until the fault; then the arm holds still, as a stalled policy would.
        sim::Action a = t < fault_step ? (*expert)->Act(**env) : hold;
        if (t < fault_step) hold = {0, 0, 0, 0, 0, 0, a[6]};
        auto step = (*env)->Step(a);
        if (!step.ok()) return Error(step.status().ToString());
      }
      episode.num_steps = end_step + 1;
      const auto decision = (*entry)->oracle.Decide((*env)->OodPredicates());
      if (!fault_ok || decision.out_of_scope || (*env)->Success()) {
        ++skipped;  // no usable ground truth (an uncovered break, or the task finished anyway)
        progress.Update(i + 1);
        continue;
      }
      const std::string file = absl::StrCat("episodes/", episode.episode_id, ".json");
      if (auto st = arbiter::WriteEpisodeFile(episode, (out / file).string()); !st.ok()) return Error(st.ToString());
      arbiter::Label l;
      l.recovery_strategy = decision.scene_valid ? arbiter::RecoveryStrategy::kRetry : arbiter::RecoveryStrategy::kReset;
      l.reset_object = decision.reset_object;
      l.failure_timestep = fault_step;
      json line = {{"episode_id", episode.episode_id},
                   {"task_id", task},
                   {"episode", file},
                   {"label", {{"recovery_strategy", l.recovery_strategy == arbiter::RecoveryStrategy::kReset ? "reset" : "retry"},
                              {"reset_object", l.reset_object.empty() ? json() : json(l.reset_object)},
                              {"failure_timestep", l.failure_timestep}}},
                   {"fault", {{"kind", sim::FaultKindName(fault.kind)}, {"object", fault.object}, {"step", fault_step},
                              {"seed", seed}, {"true_predicates", decision.true_predicates}}}};
      absl::StrAppend(&labels_text, line.dump(), "\n");
      for (const std::string& reply : SyntheticReplies(l, objects, index)) {
        absl::StrAppend(&replay_text, json{{"episode_id", episode.episode_id}, {"kind", "analysis"}, {"response", reply}}.dump(), "\n");
      }
      ++index;
      ++written;
      progress.Update(i + 1);
    }
    progress.Finish();
  }
  if (auto st = arbiter::WriteFileAtomically((out / "labels.jsonl").string(), labels_text); !st.ok()) return Error(st.ToString());
  if (auto st = arbiter::WriteFileAtomically((out / "replay_synthetic.jsonl").string(), replay_text); !st.ok()) {
    return Error(st.ToString());
  }
  std::printf("wrote %d labelled episodes to %s (labels.jsonl, replay_synthetic.jsonl); skipped %d\n", written,
              out.string().c_str(), skipped);
  return 0;
}

struct Tally {
  int correct = 0, total = 0;
  json ToJson() const {
    const Interval ci = WilsonInterval(correct, total);
    return {{"correct", correct}, {"total", total}, {"accuracy", total ? double(correct) / total : 0.0},
            {"wilson95", {ci.lo, ci.hi}}};
  }
  std::string Text() const {
    const Interval ci = WilsonInterval(correct, total);
    return total ? absl::StrFormat("%5.1f%% (%d/%d, 95%% CI %.1f-%.1f)", 100.0 * correct / total, correct, total,
                                   100 * ci.lo, 100 * ci.hi)
                 : "n/a (0 episodes)";
  }
};

int RunArbiterEval(const std::vector<std::string>& argv) {
  std::vector<std::string> with_value = {"labels", "backend", "tolerance_steps", "samples", "out", "timeout_s",
                                         "config_dir", "prompt_dir"};
  for (const auto& f : ArbiterBackendOptions()) with_value.push_back(f);
  auto args = ParseArgs(argv, with_value, {"no_json_schema"});
  if (!args.ok()) return Error(args.status().ToString());
  if (!args->Has("labels")) return Error("arbiter-eval needs --labels LABELS.jsonl");
  const std::string backend = args->Get("backend", "oracle");
  auto tolerance = args->GetInt("tolerance_steps", 10);
  auto samples = args->GetInt("samples", 1);
  auto timeout_s = args->GetDouble("timeout_s", 300);
  if (!tolerance.ok() || !samples.ok() || !timeout_s.ok()) return Error("bad numeric option");
  auto labels = arbiter::ReadLabels(args->Get("labels"));
  if (!labels.ok()) return Error(labels.status().ToString());
  auto catalog = arbiter::TaskCatalog::Load(args->Get("config_dir"), args->Get("prompt_dir"));
  if (!catalog.ok()) return Error(catalog.status().ToString());

  auto settings = ArbiterBackendSettings(*args);
  if (!settings.ok()) return Error(settings.status().ToString());
  auto analyst = arbiter::CreateAnalyst(backend, *settings, *catalog);
  if (!analyst.ok()) return Error(analyst.status().ToString());
  const bool oracle = (*analyst)->from_privileged_state();

  Tally strategy, object, timestep;
  int undecided = 0, errors = 0;
  int out_of_scope = 0, out_of_scope_undecided = 0;  // labels "unrecoverable", and the backend undecided on them
  std::vector<double> latencies_ms;
  json rows = json::array();
  auto predicted = [](const arbiter::FailureAnalysis& a) {
    return json{{"recovery_strategy", arbiter::RecoveryStrategyName(a.recovery_strategy)},
                {"reset_object", a.reset_object}, {"failure_timestep", a.failure_timestep},
                {"model_calls", a.model_calls}, {"parse_failures", a.parse_failures}};
  };
  Progress progress("arbiter-eval " + backend, static_cast<int>(labels->size()));
  for (size_t i = 0; i < labels->size(); ++i) {
    const arbiter::Label& l = (*labels)[i];
    auto episode = arbiter::ReadEpisodeFile(l.episode_path);
    if (!episode.ok()) return Error(episode.status().ToString());
    episode->episode_id = l.episode_id;
    episode->task.task_id = l.task_id;
    arbiter::CallOptions call;
    call.samples = *samples;
    call.deadline = absl::Now() + absl::Seconds(*timeout_s);
    auto a = (*analyst)->Analyze(*episode, call);
    json row = {{"episode_id", l.episode_id}, {"task_id", l.task_id}};
    if (l.unrecoverable) {
      // Out of every skill's scope: scored apart (the backend is right to stay undecided).
      ++out_of_scope;
      if (!a.ok()) {
        ++errors;
        row["error"] = a.status().ToString();
      } else {
        latencies_ms.push_back(a->latency_ms);
        const bool undecided_here = a->recovery_strategy == arbiter::RecoveryStrategy::kUndecided;
        out_of_scope_undecided += undecided_here;
        undecided += undecided_here;
        row["predicted"] = predicted(*a);
      }
      row["label"] = {{"recovery_strategy", "unrecoverable"}, {"reset_object", l.reset_object},
                      {"failure_timestep", l.failure_timestep}};
      rows.push_back(row);
      progress.Update(static_cast<int>(i + 1));
      continue;
    }
    ++strategy.total;
    const bool label_reset = l.recovery_strategy == arbiter::RecoveryStrategy::kReset;
    if (label_reset) {
      ++object.total;
      ++timestep.total;
    }
    if (!a.ok()) {
      ++errors;
      row["error"] = a.status().ToString();
    } else {
      latencies_ms.push_back(a->latency_ms);
      if (a->recovery_strategy == arbiter::RecoveryStrategy::kUndecided) ++undecided;
      const bool strategy_ok = a->recovery_strategy == l.recovery_strategy;
      const bool object_ok = label_reset && strategy_ok && a->reset_object == l.reset_object;
      const bool step_ok = object_ok && a->failure_timestep >= 0 && std::abs(a->failure_timestep - l.failure_timestep) <= *tolerance;
      strategy.correct += strategy_ok;
      object.correct += object_ok;
      timestep.correct += step_ok;
      row["predicted"] = predicted(*a);
    }
    row["label"] = {{"recovery_strategy", label_reset ? "reset" : "retry"}, {"reset_object", l.reset_object},
                    {"failure_timestep", l.failure_timestep}};
    rows.push_back(row);
    progress.Update(static_cast<int>(i + 1));
  }
  progress.Finish();
  const std::string who = oracle ? "oracle (privileged simulator state; an upper bound, not an MLLM result)" : backend;
  std::printf("arbiter-eval on %s: %zu episodes, backend %s\n", args->Get("labels").c_str(), labels->size(), who.c_str());
  std::printf("  retry/reset accuracy      %s\n", strategy.Text().c_str());
  std::printf("  reset-object accuracy     %s\n", object.Text().c_str());
  std::printf("  timestep accuracy (+-%d)  %s\n", *tolerance, timestep.Text().c_str());
  if (out_of_scope > 0) {
    std::printf("  labelled unrecoverable    %d (not in the rows above; the backend undecided on %d)\n", out_of_scope,
                out_of_scope_undecided);
  }
  std::printf("  undecided %d, errors %d, latency p50 %.3f ms, p99 %.3f ms\n", undecided, errors,
              Quantile(latencies_ms, 0.5), Quantile(latencies_ms, 0.99));
  if (args->Has("out")) {
    json report = {{"labels", args->Get("labels")}, {"backend", backend}, {"from_privileged_state", oracle},
                   {"tolerance_steps", *tolerance}, {"samples", *samples}, {"strategy", strategy.ToJson()},
                   {"reset_object", object.ToJson()}, {"timestep", timestep.ToJson()}, {"undecided", undecided},
                   {"errors", errors}, {"unrecoverable_labels", out_of_scope},
                   {"unrecoverable_undecided", out_of_scope_undecided}, {"latency_ms_p50", Quantile(latencies_ms, 0.5)},
                   {"latency_ms_p99", Quantile(latencies_ms, 0.99)}, {"episodes", rows}};
    if (auto st = arbiter::WriteFileAtomically(args->Get("out"), report.dump(2) + "\n"); !st.ok()) return Error(st.ToString());
  }
  return errors > 0 ? 1 : 0;
}

const CommandRegistrar kLabels("arbiter-labels",
                               "arbiter-labels --out DIR [--task T1,T2] [--n N] [--seed S] [--frame_every K] [--no_images]"
                               "  failure episodes with logged faults + labels for arbiter-eval",
                               &RunArbiterLabels);
const CommandRegistrar kEval("arbiter-eval",
                             "arbiter-eval --labels L.jsonl --backend oracle|openai|gemini|replay [--replay F] "
                             "[--tolerance_steps 10] [--samples K] [--out R.json]  retry/reset, object, timestep accuracy",
                             &RunArbiterEval);

}  // namespace
}  // namespace flare::cli
