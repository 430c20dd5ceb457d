// flare eval: the closed-loop evaluation farm (issue 6). Episodes of every (task, method, trial) run
// against flare-sim replicas (or in-process simulators), flare-policy (or the in-process policy) and
// the monitor; results go to SQLite as each episode ends, and an interrupted run resumes.
#include <cstdio>
#include <algorithm>
#include <filesystem>
#include <mutex>
#include <set>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "cli/cli.h"
#include "core/common/file_io.h"
#include "core/common/paths.h"
#include "core/common/stats.h"
#include "core/orchestrator/report.h"
#include "core/sim/task_spec.h"
#include "services/orchestrator/farm_setup.h"

namespace flare::cli {
namespace {

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare eval: %s\n", std::string(s.message()).c_str());
  return s.code() == absl::StatusCode::kInvalidArgument || s.code() == absl::StatusCode::kNotFound ? 2 : 1;
}

std::vector<std::string> SplitList(const std::string& s) {
  std::vector<std::string> out;
  for (absl::string_view p : absl::StrSplit(s, ',', absl::SkipEmpty())) out.emplace_back(p);
  return out;
}

int RunEval(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv,
                        {"tasks", "methods", "trials", "sim", "policy", "arbiter", "arbiter-backend", "models", "out",
                         "id", "concurrency", "seed", "videos", "fault", "replan", "monitor-every", "confirm",
                         "reset-budget", "max-resets", "config_dir", "horizon", "tls_ca", "tls_cert", "tls_key",
                         "tls_server_name", "auth_token_file", "monitor-timing", "stall-kick"},
                        {"id-from-spec"});
  if (!args.ok()) return Fail(args.status());
  orch::EvalSpec spec;
  spec.task_ids = SplitList(args->Get("tasks", "stack_d0"));
  std::vector<std::string> method_names = SplitList(args->Get("methods", "retry,oracle"));
  for (const std::string& m : method_names) {
    absl::StatusOr<orch::Method> pm = orch::ParseMethod(m);
    if (!pm.ok()) return Fail(pm.status());
    spec.methods.push_back(*pm);
  }
  auto trials = args->GetInt("trials", 50);
  auto conc = args->GetInt("concurrency", 2);
  auto videos = args->GetInt("videos", 1);
  auto replan = args->GetInt("replan", spec.runner.replan_every_steps);
  auto mon_every = args->GetInt("monitor-every", spec.runner.monitor_every_steps);
  auto confirm = args->GetInt("confirm", spec.runner.confirm_verdicts);
  auto budget = args->GetInt("reset-budget", spec.runner.reset_budget_steps);
  auto max_resets = args->GetInt("max-resets", spec.runner.max_resets);
  auto seed = args->GetInt("seed", 0);
  auto horizon = args->GetInt("horizon", 0);
  for (const auto* v : {&trials, &conc, &videos, &replan, &mon_every, &confirm, &budget, &max_resets, &seed, &horizon}) {
    if (!v->ok()) return Fail(v->status());
  }
  spec.trials = *trials;
  spec.max_concurrent = *conc;
  spec.videos_per_cell = *videos;
  spec.base_seed = static_cast<uint64_t>(*seed);
  spec.horizon_steps = *horizon;
  spec.runner.replan_every_steps = *replan;
  spec.runner.monitor_every_steps = *mon_every;
  spec.runner.confirm_verdicts = *confirm;
  spec.runner.reset_budget_steps = *budget;
  spec.runner.max_resets = *max_resets;
  absl::StatusOr<orch::MonitorTiming> timing = orch::ParseMonitorTiming(args->Get("monitor-timing", "auto"));
  if (!timing.ok()) return Fail(timing.status());
  spec.runner.monitor_timing = *timing;
  if (args->Has("stall-kick")) {
    absl::StatusOr<sim::StallKick> kick = sim::ParseStallKick(args->Get("stall-kick"));
    if (!kick.ok()) return Fail(kick.status());
    spec.runner.stall_kick = *kick;
  }
  if (args->Has("fault")) {
    auto faults = ParseFaultList(args->Get("fault"));
    if (!faults.ok()) return Fail(faults.status());
    for (const auto& [step, fault] : *faults) spec.faults.push_back({step, fault});
  }
  const std::string out_dir = args->Get("out", "out/eval");
  spec.evaluation_id = args->Get("id", "default");

  orch::FarmOptions fo;
  fo.sim_addresses = SplitList(args->Get("sim"));
  fo.policy_address = args->Get("policy");
  fo.arbiter_address = args->Get("arbiter");
  fo.arbiter_backend = args->Get("arbiter-backend");
  fo.model_dir = args->Get("models");
  fo.config_dir = args->Get("config_dir", sim::DefaultTaskConfigDir());
  // Secured services: TLS with --tls_ca (and a client certificate for mTLS), the bearer token from
  // --auth_token_file or $FLARE_AUTH_TOKEN (services/common/security.h).
  services::ClientSecurityFiles security_files;
  security_files.tls_ca_file = args->Get("tls_ca");
  security_files.tls_cert_file = args->Get("tls_cert");
  security_files.tls_key_file = args->Get("tls_key");
  security_files.tls_server_name = args->Get("tls_server_name");
  security_files.auth_token_file = args->Get("auth_token_file");
  absl::StatusOr<services::ClientSecurity> security = services::LoadClientSecurity(security_files);
  if (!security.ok()) return Fail(security.status());
  fo.security = *std::move(security);
  if (spec.trials < 1) return Fail(absl::InvalidArgumentError(absl::StrCat("--trials must be >= 1, got ", spec.trials)));
  for (orch::Method m : spec.methods) {
    if (orch::MethodUsesMonitor(m) && !orch::MethodUsesOracle(m) && fo.arbiter_address.empty()) {
      return Fail(absl::InvalidArgumentError(absl::StrCat("method '", orch::MethodName(m),
                                                          "' needs an MLLM arbiter: pass --arbiter host:port "
                                                          "(the oracle runs in-process only as methods 'oracle' and 'oracle_reset_only')")));
    }
  }
  for (const std::string& t : spec.task_ids) {
    if (auto ts = sim::LoadTaskSpec(fo.config_dir, t); !ts.ok()) return Fail(ts.status());
  }
  absl::StatusOr<orch::FarmSetup> setup = orch::MakeFarm(fo);
  if (!setup.ok()) return Fail(setup.status());
  for (const std::string& t : spec.task_ids) {
    for (orch::Method m : spec.methods) {
      absl::StatusOr<orch::MethodAdapters> a = orch::AdaptersFor(t, m, setup->adapter_ids);
      if (!a.ok()) return Fail(a.status());
      spec.adapters[t][m] = *a;
    }
  }
  if (args->Has("id-from-spec")) spec.evaluation_id += "-" + orch::SpecDigest(spec);
  spec.out_dir = out_dir + "/" + spec.evaluation_id;
  std::error_code ec;
  std::filesystem::create_directories(spec.out_dir, ec);
  if (ec) return Fail(absl::UnavailableError(absl::StrCat("cannot create ", spec.out_dir, ": ", ec.message())));
  const std::string db_path = out_dir + "/results.sqlite";
  absl::StatusOr<std::unique_ptr<orch::ResultsDb>> db = orch::ResultsDb::Open(db_path);
  if (!db.ok()) return Fail(db.status());

  const int total = static_cast<int>(spec.task_ids.size() * spec.methods.size()) * spec.trials;
  std::fprintf(stderr, "flare eval '%s': %zu task(s) x %zu method(s) x %d trials = %d episodes; %s\n",
               spec.evaluation_id.c_str(), spec.task_ids.size(), spec.methods.size(), spec.trials, total,
               setup->description.c_str());
  // Latencies of this run, for the summary line (the benchmark reads it).
  std::mutex lat_mu;
  std::vector<double> control_ms, policy_ms, sim_ms, monitor_ms;
  setup->links.on_episode = [&](const orch::EpisodeRow&, const orch::EpisodeOutcome* o) {
    if (o == nullptr) return;
    std::lock_guard<std::mutex> l(lat_mu);
    control_ms.insert(control_ms.end(), o->control_step_ms.begin(), o->control_step_ms.end());
    policy_ms.insert(policy_ms.end(), o->policy_ms.begin(), o->policy_ms.end());
    sim_ms.insert(sim_ms.end(), o->sim_ms.begin(), o->sim_ms.end());
    monitor_ms.insert(monitor_ms.end(), o->monitor_ms.begin(), o->monitor_ms.end());
  };
  absl::StatusOr<std::set<orch::EpisodeKey>> stored = (*db)->FinishedEpisodes(spec.evaluation_id);
  if (!stored.ok()) return Fail(stored.status());
  if (!stored->empty()) std::fprintf(stderr, "resuming: %zu episode(s) already stored\n", stored->size());
  Progress bar("eval", std::max<int>(0, total - static_cast<int>(stored->size())));
  absl::StatusOr<orch::FarmStats> stats = orch::RunEvaluation(
      spec, fo.config_dir, setup->links, **db, [&](const orch::FarmProgress& p) {
        bar.Update(p.done - p.skipped, absl::StrFormat("success %d/%d (%.0f%%)", p.successes, p.counted,
                                                       p.counted ? 100.0 * p.successes / p.counted : 0.0));
      });
  bar.Finish();
  if (!stats.ok()) return Fail(stats.status());

  absl::StatusOr<std::vector<orch::EpisodeRow>> rows = (*db)->Episodes(spec.evaluation_id);
  if (!rows.ok()) return Fail(rows.status());
  const std::vector<orch::CellSummary> cells = orch::Summarize(*rows);
  const std::string table = orch::MarkdownTable(cells), detail = orch::MarkdownDetail(cells);
  std::string report = absl::StrCat("# Evaluation ", spec.evaluation_id, "\n\n", setup->description, "\n\n",
                                    "Success rate in % with the Wilson 95% interval, ", spec.trials,
                                    " trials per cell, seeds from base seed ", spec.base_seed,
                                    " (per task and trial, the same for every method).",
                                    " The methods 'oracle' and 'oracle_reset_only' decide resets from privileged simulator state",
                                    " (an upper bound on a monitor, not an MLLM).\n\n", table,
                                    "\n", detail);
  const std::vector<orch::PairedComparison> pairs = orch::ComparePaired(*rows);
  const std::string paired = pairs.empty() ? "" : orch::MarkdownPaired(pairs) + "\n";
  if (!pairs.empty()) {
    absl::StrAppend(&report, "\nThe methods trial by trial (the same seeds; an episode only one of two methods won ",
                    "is a discordant pair; p is the exact two-sided McNemar test on them):\n\n", paired);
  }
  std::string resets_md;
  if (absl::StatusOr<std::vector<orch::ResetSummary>> resets = orch::SummarizeResets(*rows); !resets.ok()) {
    std::fprintf(stderr, "flare eval: the resets per skill are left out of the report: %s\n",
                 resets.status().ToString().c_str());
  } else if (!resets->empty()) {
    resets_md = orch::MarkdownResets(*resets) + "\n";
    absl::StrAppend(&report, absl::EndsWith(report, "\n\n") ? "" : "\n",
                    "The resets per reset skill (from each episode's recorded transitions; a reset ends by the ",
                    "skill's success, by running out its budget, or with the episode):\n\n", resets_md);
  }
  for (const auto& [path, content] :
       std::vector<std::pair<std::string, std::string>>{{spec.out_dir + "/report.md", report},
                                                        {spec.out_dir + "/results.json", orch::SummaryJson(cells)},
                                                        {spec.out_dir + "/results.csv", orch::SummaryCsv(cells)}}) {
    if (absl::Status s = WriteFileAtomically(path, content); !s.ok()) return Fail(s);
  }
  if (absl::Status s = orch::WriteBarChartPng(cells, "success rate (Wilson 95%) - " + spec.evaluation_id,
                                              spec.out_dir + "/success.png");
      !s.ok()) {
    return Fail(s);
  }
  std::printf("%s\n%s\n%s%s", table.c_str(), detail.c_str(), paired.c_str(), resets_md.c_str());
  std::printf("ran %d episode(s) in %.0f s (%d skipped as already stored, %d infrastructure retries): %.0f episodes/hour\n",
              stats->episodes_run, stats->wall_s, stats->skipped, stats->infra_retries,
              stats->wall_s > 0 ? 3600.0 * stats->episodes_run / stats->wall_s : 0.0);
  auto q = [](const std::vector<double>& v, double p) { return Quantile(v, p); };
  std::printf("latency ms p50/p99: control step %.3f/%.3f, policy %.3f/%.3f, sim %.3f/%.3f, monitor %.3f/%.3f (%zu steps)\n",
              q(control_ms, 0.5), q(control_ms, 0.99), q(policy_ms, 0.5), q(policy_ms, 0.99), q(sim_ms, 0.5),
              q(sim_ms, 0.99), q(monitor_ms, 0.5), q(monitor_ms, 0.99), control_ms.size());
  std::printf("results: %s (evaluation '%s')\nreport:  %s/report.md, results.json, results.csv, success.png%s\n",
              db_path.c_str(), spec.evaluation_id.c_str(), spec.out_dir.c_str(),
              spec.videos_per_cell > 0 ? ", videos/" : "");
  return 0;
}

const CommandRegistrar kReg("eval",
                            "eval --tasks T1,T2 --methods base,retry,flare,reset_only,oracle,oracle_reset_only --trials N [--sim H:P,...] "
                            "[--policy H:P] [--arbiter H:P] [--out DIR] [--id ID] [--tls_ca PEM [--tls_server_name N] "
                            "[--tls_cert PEM --tls_key PEM]] [--auth_token_file F] [--monitor-timing auto|lockstep|async] [--stall-kick STILL[:M[:GRIP]]] [--id-from-spec]  "
                            "closed-loop evaluation",
                            &RunEval);

}  // namespace
}  // namespace flare::cli
