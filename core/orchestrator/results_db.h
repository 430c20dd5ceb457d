// The evaluation results store: one SQLite row per finished episode, written as the episode ends,
// so an interrupted evaluation resumes by skipping what is there. The primary key
// (evaluation, task, method, trial) makes counting an episode twice impossible.
#pragma once

#include <memory>
#include <set>
#include <string>
#include <tuple>
#include <vector>

#include "absl/status/statusor.h"

struct sqlite3;

namespace flare::orch {

struct EpisodeRow {
  std::string evaluation_id;
  std::string task_id;
  std::string method;
  int trial = 0;
  uint64_t seed = 0;
  std::string outcome;  // "success" | "failure" | "error" (errors are left out of success rates)
  std::string failure_reason;
  int steps = 0;
  int resets_started = 0;
  int resets_succeeded = 0;
  int adapter_swaps = 0;
  bool monitor_unavailable = false;
  int infra_retries = 0;  // attempts that ended in an infrastructure fault before this one
  bool had_fault = false;  // a fault was injected on schedule
  std::string worker;      // the sim replica that ran it
  double wall_s = 0;
  std::string events_json;
  std::string error;
  std::string video_path;
};

using EpisodeKey = std::tuple<std::string, std::string, int>;  // task, method, trial

class ResultsDb {
 public:
  // Opens (creating) the database file; WAL journal so readers never block the writer.
  static absl::StatusOr<std::unique_ptr<ResultsDb>> Open(const std::string& path);
  ~ResultsDb();
  ResultsDb(const ResultsDb&) = delete;
  ResultsDb& operator=(const ResultsDb&) = delete;

  // Records an evaluation's spec; ALREADY_EXISTS when the id is known with a different spec.
  absl::Status RegisterEvaluation(const std::string& evaluation_id, const std::string& spec_json);
  // Inserts one episode; ALREADY_EXISTS when that (evaluation, task, method, trial) is stored.
  absl::Status InsertEpisode(const EpisodeRow& row);
  absl::StatusOr<std::set<EpisodeKey>> FinishedEpisodes(const std::string& evaluation_id);
  absl::StatusOr<std::vector<EpisodeRow>> Episodes(const std::string& evaluation_id);

 private:
  explicit ResultsDb(sqlite3* db);
  absl::Status Exec(const std::string& sql);
  sqlite3* db_;
};

}  // namespace flare::orch
