// The evaluation farm: every (task, method, trial) episode of an evaluation, fanned out over one
// or more simulator replicas with bounded concurrency. Results go to the ResultsDb as each episode
// ends; a rerun with the same evaluation id skips what is stored. An episode whose worker fails
// (an infrastructure fault) is retried on another replica and recorded as an infrastructure retry,
// never as a task failure.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/orchestrator/episode.h"
#include "core/orchestrator/results_db.h"

namespace flare::orch {

struct MethodAdapters {
  std::string task_adapter_id;
  std::map<std::string, std::string> reset_adapter_ids;  // object -> adapter
};

struct EvalSpec {
  std::string evaluation_id;
  std::vector<std::string> task_ids;
  std::vector<Method> methods;
  int trials = 50;
  uint64_t base_seed = 0;
  int horizon_steps = 0;  // 0: each task's own horizon
  std::map<std::string, std::map<Method, MethodAdapters>> adapters;  // task -> method -> adapters
  // Faults injected in every episode at these steps (the fault's seed is mixed with the episode's).
  std::vector<ScheduledFault> faults;
  int max_concurrent = 2;
  int max_infra_retries = 3;
  int videos_per_cell = 0;  // annotated mp4s of the first trials of every (task, method)
  std::string out_dir;      // videos go to <out_dir>/videos
  RunnerOptions runner;
};

// The seed of one episode: a function of (base seed, task, trial) only, so every method meets the
// same initial scenes and any episode can be re-run alone.
uint64_t EpisodeSeed(uint64_t base_seed, const std::string& task_id, int trial);

// A JSON rendering of the spec (stored with the evaluation; resuming requires the same one).
std::string SpecJson(const EvalSpec& spec);
// Eight hex digits of a 64-bit FNV-1a hash of SpecJson: the same for the same spec (adapters
// resolved), different when anything in it changes, a runner option included. `flare eval
// --id-from-spec` appends it to the id, so a rerun of an unchanged job resumes and a changed one
// (another binary with new runner options, say) starts its own evaluation.
std::string SpecDigest(const EvalSpec& spec);

// How the farm reaches the services.
struct FarmLinks {
  int num_sim_replicas = 1;
  std::function<absl::StatusOr<std::unique_ptr<SimLink>>(int replica)> make_sim;
  std::function<absl::StatusOr<std::unique_ptr<PolicyLink>>()> make_policy;
  // For methods with a monitor; the oracle method asks for the oracle backend.
  std::function<absl::StatusOr<std::unique_ptr<MonitorLink>>(Method)> make_monitor;
  // Checked before anything runs, when set: NOT_FOUND for an adapter the policy server lacks.
  std::function<absl::Status(const std::string& adapter_id)> check_adapter;
  // Observers (metrics): each stored episode with its outcome (null for an error), each
  // infrastructure retry, episodes starting and ending. Called from worker threads.
  std::function<void(const EpisodeRow&, const EpisodeOutcome*)> on_episode;
  std::function<void(const std::string& task_id, const std::string& method)> on_infra_retry;
  std::function<void(int delta)> on_in_flight;
};

// Rejects an invalid spec before anything runs, naming the problem: no tasks, an unknown task
// (NOT_FOUND), no methods, trials < 1, concurrency < 1, a method without its task adapter, a
// monitored method without reset adapters.
absl::Status ValidateSpec(const EvalSpec& spec, const std::string& config_dir, const FarmLinks& links);

struct FarmProgress {
  int done = 0;        // episodes stored, including those found from an earlier run
  int total = 0;
  int skipped = 0;     // already stored when this run began
  int successes = 0;   // among done (success / failure only)
  int counted = 0;     // done episodes that count (not errors)
  double eta_s = 0;
  const EpisodeRow* latest = nullptr;
};
using ProgressFn = std::function<void(const FarmProgress&)>;

struct FarmStats {
  int episodes_run = 0;
  int skipped = 0;
  int infra_retries = 0;
  double wall_s = 0;
};

absl::StatusOr<FarmStats> RunEvaluation(const EvalSpec& spec, const std::string& config_dir, const FarmLinks& links,
                                        ResultsDb& db, const ProgressFn& progress = nullptr);

// Infrastructure faults (the episode is retried elsewhere): UNAVAILABLE, DEADLINE_EXCEEDED,
// ABORTED, CANCELLED, UNKNOWN. Anything else is the episode's own error.
bool IsInfrastructureFault(const absl::Status& s);

}  // namespace flare::orch
