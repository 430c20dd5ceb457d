// Results per (task, method) from stored episodes, and their renderings: a Markdown table shaped
// like the paper's Table 1 (methods as rows, tasks as columns, the mean last), JSON, CSV, and a
// PNG bar chart with the Wilson intervals.
#pragma once

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/orchestrator/results_db.h"

namespace flare::orch {

struct CellSummary {
  std::string task_id;
  std::string method;
  int episodes = 0;   // success + failure (errors are not counted)
  int successes = 0;
  int errors = 0;     // episodes that ended in a service error after all retries
  double rate = 0;
  double wilson_lo = 0, wilson_hi = 0;  // 95%
  double mean_steps = 0;
  int resets_started = 0;
  int resets_succeeded = 0;
  // Successes with a fault injected and no reset: the retry-capable policy recovered by itself.
  int recoveries_without_reset = 0;
  int infra_retries = 0;
  int monitor_unavailable = 0;  // episodes in which the monitor timed out or failed at least once
};

// In the order tasks and methods first appear in `rows`.
std::vector<CellSummary> Summarize(const std::vector<EpisodeRow>& rows);

// Methods as rows, tasks as columns plus the mean over tasks: "rate% [lo, hi]" per cell.
std::string MarkdownTable(const std::vector<CellSummary>& cells);
// A detail table: one row per (task, method) with every count.
std::string MarkdownDetail(const std::vector<CellSummary>& cells);
std::string SummaryJson(const std::vector<CellSummary>& cells);
std::string SummaryCsv(const std::vector<CellSummary>& cells);

// Two methods on the same trials of one task. The farm gives a trial the same seed under every
// method, and a monitored method's episode is the task adapter's own until the monitor first acts,
// so comparing the methods trial by trial is much sharper than comparing two success rates.
struct PairedComparison {
  std::string task_id, method_a, method_b;
  int trials = 0;              // trials both methods finished (success or failure; errors left out)
  int only_a = 0, only_b = 0;  // trials only A won, only B won
  double p_value = 1;          // exact two-sided McNemar test (McNemarExactP)
};
// Every pair of methods of each task (A listed before B, in the order of first appearance in
// `rows`), matched by trial.
std::vector<PairedComparison> ComparePaired(const std::vector<EpisodeRow>& rows);
// One row per pair: "only A / only B of N paired trials, p".
std::string MarkdownPaired(const std::vector<PairedComparison>& pairs);

// The resets of each (task, method, reset object), read from the state machine's transitions that
// every episode stores (EpisodeRow::events_json): how each reset ended, and how the episodes that
// had one ended. The cell totals (CellSummary) cannot tell the skills apart or a reset that ran out
// its budget from one the episode's end cut short.
struct ResetSummary {
  std::string task_id, method, object;
  int started = 0;
  int ended_by_success = 0;  // the skill's success condition (trigger scene_valid)
  int ended_by_budget = 0;   // the reset budget ran out and the task adapter took over
  int episodes = 0;          // episodes with at least one reset of this object
  int episodes_won = 0;      // of those, the ones that succeeded
};
// In the order (task, method, object) first appear; episodes that ended in an error add nothing.
// InvalidArgument naming the episode (task, method, trial) when its events are not a JSON array
// of objects with string "from", "to", "trigger" and "object".
absl::StatusOr<std::vector<ResetSummary>> SummarizeResets(const std::vector<EpisodeRow>& rows);
std::string MarkdownResets(const std::vector<ResetSummary>& resets);

// Writes a grouped bar chart (tasks on x, one bar per method, Wilson intervals as whiskers).
absl::Status WriteBarChartPng(const std::vector<CellSummary>& cells, const std::string& title,
                              const std::string& path);



}  // namespace flare::orch
