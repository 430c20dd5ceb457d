#include "core/orchestrator/results_db.h"

#include <sqlite3.h>

#include <mutex>

#include "absl/strings/str_cat.h"

namespace flare::orch {
namespace {

std::mutex& DbMutex() {
  static std::mutex mu;
  return mu;
}

// A prepared statement that finalises itself.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) { rc_ = sqlite3_prepare_v2(db, sql, -1, &s_, nullptr); }
  ~Stmt() { sqlite3_finalize(s_); }
  bool ok() const { return rc_ == SQLITE_OK; }
  sqlite3_stmt* get() { return s_; }
  std::string error() const { return sqlite3_errmsg(db_); }
  void Text(int i, const std::string& v) { sqlite3_bind_text(s_, i, v.c_str(), -1, SQLITE_TRANSIENT); }
  void Int(int i, int64_t v) { sqlite3_bind_int64(s_, i, v); }
  void Real(int i, double v) { sqlite3_bind_double(s_, i, v); }

 private:
  sqlite3* db_;
  sqlite3_stmt* s_ = nullptr;
  int rc_;
};

std::string ColText(sqlite3_stmt* s, int i) {
  const unsigned char* t = sqlite3_column_text(s, i);
  return t ? reinterpret_cast<const char*>(t) : "";
}

}  // namespace

ResultsDb::ResultsDb(sqlite3* db) : db_(db) {}
ResultsDb::~ResultsDb() { sqlite3_close(db_); }

absl::Status ResultsDb::Exec(const std::string& sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
    std::string msg = err ? err : "unknown error";
    sqlite3_free(err);
    return absl::InternalError(absl::StrCat("sqlite: ", msg));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<ResultsDb>> ResultsDb::Open(const std::string& path) {
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    std::string msg = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return absl::UnavailableError(absl::StrCat("cannot open results database '", path, "': ", msg));
  }
  sqlite3_busy_timeout(db, 5000);
  std::unique_ptr<ResultsDb> out(new ResultsDb(db));
  absl::Status s = out->Exec(
      "PRAGMA journal_mode=WAL;"
      "CREATE TABLE IF NOT EXISTS evaluations(id TEXT PRIMARY KEY, spec_json TEXT NOT NULL,"
      " created_at TEXT DEFAULT CURRENT_TIMESTAMP);"
      "CREATE TABLE IF NOT EXISTS episodes(evaluation_id TEXT NOT NULL, task TEXT NOT NULL, method TEXT NOT NULL,"
      " trial INTEGER NOT NULL, seed INTEGER NOT NULL, outcome TEXT NOT NULL, failure_reason TEXT,"
      " steps INTEGER, resets_started INTEGER, resets_succeeded INTEGER, adapter_swaps INTEGER,"
      " monitor_unavailable INTEGER, infra_retries INTEGER, had_fault INTEGER, worker TEXT, wall_s REAL,"
      " events_json TEXT, error TEXT, video_path TEXT, finished_at TEXT DEFAULT CURRENT_TIMESTAMP,"
      " PRIMARY KEY(evaluation_id, task, method, trial));");
  if (!s.ok()) return absl::InternalError(absl::StrCat("results database '", path, "': ", s.message()));
  return out;
}

absl::Status ResultsDb::RegisterEvaluation(const std::string& evaluation_id, const std::string& spec_json) {
  std::lock_guard<std::mutex> l(DbMutex());
  Stmt q(db_, "SELECT spec_json FROM evaluations WHERE id = ?");
  if (!q.ok()) return absl::InternalError(q.error());
  q.Text(1, evaluation_id);
  if (sqlite3_step(q.get()) == SQLITE_ROW) {
    if (ColText(q.get(), 0) != spec_json) {
      return absl::AlreadyExistsError(absl::StrCat(
          "evaluation '", evaluation_id, "' exists with a different spec; pick another id or the same spec to resume"));
    }
    return absl::OkStatus();
  }
  Stmt ins(db_, "INSERT INTO evaluations(id, spec_json) VALUES(?, ?)");
  ins.Text(1, evaluation_id);
  ins.Text(2, spec_json);
  if (sqlite3_step(ins.get()) != SQLITE_DONE) return absl::InternalError(absl::StrCat("sqlite: ", ins.error()));
  return absl::OkStatus();
}

absl::Status ResultsDb::InsertEpisode(const EpisodeRow& r) {
  std::lock_guard<std::mutex> l(DbMutex());
  Stmt s(db_,
         "INSERT INTO episodes(evaluation_id, task, method, trial, seed, outcome, failure_reason, steps,"
         " resets_started, resets_succeeded, adapter_swaps, monitor_unavailable, infra_retries, had_fault, worker,"
         " wall_s, events_json, error, video_path) VALUES(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
  if (!s.ok()) return absl::InternalError(s.error());
  s.Text(1, r.evaluation_id);
  s.Text(2, r.task_id);
  s.Text(3, r.method);
  s.Int(4, r.trial);
  s.Int(5, static_cast<int64_t>(r.seed));
  s.Text(6, r.outcome);
  s.Text(7, r.failure_reason);
  s.Int(8, r.steps);
  s.Int(9, r.resets_started);
  s.Int(10, r.resets_succeeded);
  s.Int(11, r.adapter_swaps);
  s.Int(12, r.monitor_unavailable);
  s.Int(13, r.infra_retries);
  s.Int(14, r.had_fault);
  s.Text(15, r.worker);
  s.Real(16, r.wall_s);
  s.Text(17, r.events_json);
  s.Text(18, r.error);
  s.Text(19, r.video_path);
  const int rc = sqlite3_step(s.get());
  if (rc == SQLITE_CONSTRAINT) {
    return absl::AlreadyExistsError(absl::StrCat("episode ", r.task_id, "/", r.method, "/", r.trial,
                                                 " of evaluation '", r.evaluation_id, "' is already stored"));
  }
  if (rc != SQLITE_DONE) return absl::InternalError(absl::StrCat("sqlite: ", s.error()));
  return absl::OkStatus();
}

absl::StatusOr<std::set<EpisodeKey>> ResultsDb::FinishedEpisodes(const std::string& evaluation_id) {
  std::lock_guard<std::mutex> l(DbMutex());
  Stmt q(db_, "SELECT task, method, trial FROM episodes WHERE evaluation_id = ?");
  if (!q.ok()) return absl::InternalError(q.error());
  q.Text(1, evaluation_id);
  std::set<EpisodeKey> out;
  while (sqlite3_step(q.get()) == SQLITE_ROW) {
    out.insert({ColText(q.get(), 0), ColText(q.get(), 1), sqlite3_column_int(q.get(), 2)});
  }
  return out;
}

absl::StatusOr<std::vector<EpisodeRow>> ResultsDb::Episodes(const std::string& evaluation_id) {
  std::lock_guard<std::mutex> l(DbMutex());
  Stmt q(db_,
         "SELECT evaluation_id, task, method, trial, seed, outcome, failure_reason, steps, resets_started,"
         " resets_succeeded, adapter_swaps, monitor_unavailable, infra_retries, had_fault, worker, wall_s,"
         " events_json, error, video_path FROM episodes WHERE evaluation_id = ? ORDER BY task, method, trial");
  if (!q.ok()) return absl::InternalError(q.error());
  q.Text(1, evaluation_id);
  std::vector<EpisodeRow> out;
  while (sqlite3_step(q.get()) == SQLITE_ROW) {
    sqlite3_stmt* s = q.get();
    EpisodeRow r;
    r.evaluation_id = ColText(s, 0);
    r.task_id = ColText(s, 1);
    r.method = ColText(s, 2);
    r.trial = sqlite3_column_int(s, 3);
    r.seed = static_cast<uint64_t>(sqlite3_column_int64(s, 4));
    r.outcome = ColText(s, 5);
    r.failure_reason = ColText(s, 6);
    r.steps = sqlite3_column_int(s, 7);
    r.resets_started = sqlite3_column_int(s, 8);
    r.resets_succeeded = sqlite3_column_int(s, 9);
    r.adapter_swaps = sqlite3_column_int(s, 10);
    r.monitor_unavailable = sqlite3_column_int(s, 11) != 0;
    r.infra_retries = sqlite3_column_int(s, 12);
    r.had_fault = sqlite3_column_int(s, 13) != 0;
    r.worker = ColText(s, 14);
    r.wall_s = sqlite3_column_double(s, 15);
    r.events_json = ColText(s, 16);
    r.error = ColText(s, 17);
    r.video_path = ColText(s, 18);
    out.push_back(std::move(r));
  }
  return out;
}

}  // namespace flare::orch
