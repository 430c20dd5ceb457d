// The evaluation farm over in-process simulators: a real SQLite file, resume without losing or
// duplicating episodes, infrastructure retries on another replica, spec validation, reports.
#include "core/orchestrator/eval_farm.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <opencv2/imgcodecs.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/orchestrator/report.h"
#include "core/sim/task_spec.h"
#include "tests/orchestrator_fakes.h"

namespace flare::orch {
namespace {

std::string TempPath(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "/farm_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  return dir + "/" + name;
}

EvalSpec SmallSpec(const std::string& id) {
  EvalSpec s;
  s.evaluation_id = id;
  s.task_ids = {"stack_d0"};
  s.methods = {Method::kBase, Method::kRetry};
  s.trials = 2;
  s.base_seed = 11;
  s.adapters["stack_d0"][Method::kBase] = {"stack_d0_base", {}};
  s.adapters["stack_d0"][Method::kRetry] = {"stack_d0_retry", {}};
  s.max_concurrent = 2;
  return s;
}

// Each worker gets its own in-process simulator; the policy follows the scripted expert of the
// simulator the worker used last (one simulator per worker, so they pair up). Replica 0 dies at
// step `die_at` of every episode when set.
struct Farm {
  int die_at_replica0 = -1;
  std::mutex mu;
  std::map<std::thread::id, InProcessSim*> sim_of_thread;

  FarmLinks Links(int replicas) {
    FarmLinks l;
    l.num_sim_replicas = replicas;
    l.make_sim = [this](int replica) -> absl::StatusOr<std::unique_ptr<SimLink>> {
      auto inner = std::make_unique<InProcessSim>(sim::DefaultTaskConfigDir());
      std::lock_guard<std::mutex> g(mu);
      auto s = std::make_unique<testing::DyingSim>(std::move(inner), replica == 0 ? die_at_replica0 : -1);
      sim_of_thread[std::this_thread::get_id()] = s->inner();
      return std::unique_ptr<SimLink>(std::move(s));
    };
    l.make_policy = [this]() -> absl::StatusOr<std::unique_ptr<PolicyLink>> {
      std::lock_guard<std::mutex> g(mu);
      return std::unique_ptr<PolicyLink>(new testing::ExpertPolicy(sim_of_thread[std::this_thread::get_id()]));
    };
    return l;
  }
};

TEST(ResultsDbTest, StoresEpisodesOnceAndListsThem) {
  auto db = ResultsDb::Open(TempPath("once.sqlite"));
  ASSERT_TRUE(db.ok()) << db.status();
  ASSERT_TRUE((*db)->RegisterEvaluation("e1", "{}").ok());
  EpisodeRow r;
  r.evaluation_id = "e1";
  r.task_id = "stack_d0";
  r.method = "retry";
  r.trial = 4;
  r.seed = 99;
  r.outcome = "success";
  ASSERT_TRUE((*db)->InsertEpisode(r).ok());
  EXPECT_EQ((*db)->InsertEpisode(r).code(), absl::StatusCode::kAlreadyExists);
  auto finished = (*db)->FinishedEpisodes("e1");
  ASSERT_TRUE(finished.ok());
  EXPECT_EQ(finished->size(), 1u);
  EXPECT_TRUE(finished->count({"stack_d0", "retry", 4}));
  auto rows = (*db)->Episodes("e1");
  ASSERT_TRUE(rows.ok());
  ASSERT_EQ(rows->size(), 1u);
  EXPECT_EQ((*rows)[0].seed, 99u);
}

TEST(ResultsDbTest, AReusedIdWithAnotherSpecIsRefused) {
  auto db = ResultsDb::Open(TempPath("spec.sqlite"));
  ASSERT_TRUE(db.ok());
  ASSERT_TRUE((*db)->RegisterEvaluation("e1", "{\"a\":1}").ok());
  EXPECT_TRUE((*db)->RegisterEvaluation("e1", "{\"a\":1}").ok());
  EXPECT_EQ((*db)->RegisterEvaluation("e1", "{\"a\":2}").code(), absl::StatusCode::kAlreadyExists);
}

TEST(ResultsDbTest, AnUnopenablePathIsUnavailable) {
  EXPECT_EQ(ResultsDb::Open("/nonexistent-dir/x/y.sqlite").status().code(), absl::StatusCode::kUnavailable);
}

TEST(FarmTest, SeedsDependOnTaskAndTrialOnly) {
  EXPECT_EQ(EpisodeSeed(1, "stack_d0", 3), EpisodeSeed(1, "stack_d0", 3));
  EXPECT_NE(EpisodeSeed(1, "stack_d0", 3), EpisodeSeed(1, "stack_d0", 4));
  EXPECT_NE(EpisodeSeed(1, "stack_d0", 3), EpisodeSeed(1, "stack_d1", 3));
  EXPECT_NE(EpisodeSeed(1, "stack_d0", 3), EpisodeSeed(2, "stack_d0", 3));
}

TEST(FarmTest, TheSpecDigestFollowsEveryPartOfTheSpecButTheId) {
  const EvalSpec spec = SmallSpec("a");
  const std::string d = SpecDigest(spec);
  ASSERT_EQ(d.size(), 8u);
  EXPECT_EQ(d.find_first_not_of("0123456789abcdef"), std::string::npos) << d;
  EXPECT_EQ(SpecDigest(SmallSpec("b")), d) << "the id is not part of the spec";
  EvalSpec timing = spec;
  timing.runner.monitor_timing = MonitorTiming::kAsync;
  EXPECT_NE(SpecDigest(timing), d);
  EvalSpec trials = spec;
  ++trials.trials;
  EXPECT_NE(SpecDigest(trials), d);
}

TEST(FarmTest, RunsEveryEpisodeAndResumesWithoutDuplicates) {
  const std::string path = TempPath("resume.sqlite");
  auto db = ResultsDb::Open(path);
  ASSERT_TRUE(db.ok());
  EvalSpec spec = SmallSpec("resume");
  // An earlier, interrupted run stored one episode.
  ASSERT_TRUE((*db)->RegisterEvaluation("resume", SpecJson(spec)).ok());
  EpisodeRow earlier;
  earlier.evaluation_id = "resume";
  earlier.task_id = "stack_d0";
  earlier.method = "base";
  earlier.trial = 0;
  earlier.seed = EpisodeSeed(11, "stack_d0", 0);
  earlier.outcome = "failure";
  ASSERT_TRUE((*db)->InsertEpisode(earlier).ok());

  Farm farm;
  std::vector<int> done_seen;
  auto stats = RunEvaluation(spec, sim::DefaultTaskConfigDir(), farm.Links(1), **db,
                             [&](const FarmProgress& p) { done_seen.push_back(p.done); });
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->skipped, 1);
  EXPECT_EQ(stats->episodes_run, 3);
  EXPECT_EQ(done_seen.back(), 4);
  auto rows = (*db)->Episodes("resume");
  ASSERT_TRUE(rows.ok());
  ASSERT_EQ(rows->size(), 4u);
  for (const EpisodeRow& r : *rows) {
    EXPECT_EQ(r.seed, EpisodeSeed(11, r.task_id, r.trial));
    if (!(r.method == "base" && r.trial == 0)) EXPECT_EQ(r.outcome, "success") << r.method << r.trial << r.error;
  }
  // A second run finds everything done.
  auto again = RunEvaluation(spec, sim::DefaultTaskConfigDir(), farm.Links(1), **db);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->episodes_run, 0);
  EXPECT_EQ(again->skipped, 4);
}

TEST(FarmTest, AnEpisodeWhoseWorkerDiesIsRetriedOnAnotherReplica) {
  auto db = ResultsDb::Open(TempPath("infra.sqlite"));
  ASSERT_TRUE(db.ok());
  EvalSpec spec = SmallSpec("infra");
  spec.trials = 1;
  spec.max_concurrent = 1;
  Farm farm;
  farm.die_at_replica0 = 15;
  auto stats = RunEvaluation(spec, sim::DefaultTaskConfigDir(), farm.Links(2), **db);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->episodes_run, 2);
  EXPECT_EQ(stats->infra_retries, 2);  // worker 0 starts every job on replica 0, which dies
  auto rows = (*db)->Episodes("infra");
  ASSERT_TRUE(rows.ok());
  for (const EpisodeRow& r : *rows) {
    EXPECT_EQ(r.outcome, "success");
    EXPECT_EQ(r.infra_retries, 1);
  }
}

TEST(FarmTest, RetriesEndInAnErrorThatIsNotATaskFailure) {
  auto db = ResultsDb::Open(TempPath("error.sqlite"));
  ASSERT_TRUE(db.ok());
  EvalSpec spec = SmallSpec("error");
  spec.methods = {Method::kRetry};
  spec.trials = 1;
  spec.max_infra_retries = 2;
  Farm farm;
  farm.die_at_replica0 = 3;
  auto stats = RunEvaluation(spec, sim::DefaultTaskConfigDir(), farm.Links(1), **db);
  ASSERT_TRUE(stats.ok());
  auto rows = (*db)->Episodes("error");
  ASSERT_EQ(rows->size(), 1u);
  EXPECT_EQ((*rows)[0].outcome, "error");
  EXPECT_EQ((*rows)[0].infra_retries, 2);
  std::vector<CellSummary> cells = Summarize(*rows);
  ASSERT_EQ(cells.size(), 1u);
  EXPECT_EQ(cells[0].episodes, 0);
  EXPECT_EQ(cells[0].errors, 1);
}

TEST(FarmTest, InvalidSpecsAreRejectedBeforeAnythingRuns) {
  Farm farm;
  FarmLinks links = farm.Links(1);
  const std::string dir = sim::DefaultTaskConfigDir();
  EvalSpec s = SmallSpec("bad");
  s.task_ids = {"no_such_task"};
  EXPECT_EQ(ValidateSpec(s, dir, links).code(), absl::StatusCode::kNotFound);
  s = SmallSpec("bad");
  s.trials = 0;
  EXPECT_EQ(ValidateSpec(s, dir, links).code(), absl::StatusCode::kInvalidArgument);
  s = SmallSpec("bad");
  s.methods.push_back(Method::kFlare);  // no adapters for it
  absl::Status st = ValidateSpec(s, dir, links);
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("flare"), std::string::npos);
  s.adapters["stack_d0"][Method::kFlare] = {"stack_d0_retry", {}};
  // stack_d0 has no reset skills: the monitor runs with nothing to reset.
  EXPECT_TRUE(ValidateSpec(s, dir, links).ok());
  // coffee_d0 has two: flare without any reset adapter is refused by name.
  s.task_ids = {"coffee_d0"};
  for (Method m : s.methods) s.adapters["coffee_d0"][m] = {"coffee_d0_retry", {}};
  st = ValidateSpec(s, dir, links);
  EXPECT_EQ(st.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("needs reset adapters"), std::string::npos) << st.message();
  s = SmallSpec("bad");
  links.check_adapter = [](const std::string& id) {
    return id == "stack_d0_base" ? absl::NotFoundError("adapter 'stack_d0_base' is not loaded") : absl::OkStatus();
  };
  EXPECT_EQ(ValidateSpec(s, dir, links).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(ParseMethod("magic").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(ReportTest, TablesCarryWilsonIntervalsAndTheMean) {
  std::vector<EpisodeRow> rows;
  for (int i = 0; i < 10; ++i) {
    EpisodeRow r;
    r.task_id = "stack_d0";
    r.method = "retry";
    r.trial = i;
    r.outcome = i < 8 ? "success" : "failure";
    r.steps = 100;
    rows.push_back(r);
    r.task_id = "coffee_d0";
    r.outcome = i < 5 ? "success" : "failure";
    rows.push_back(r);
  }
  std::vector<CellSummary> cells = Summarize(rows);
  ASSERT_EQ(cells.size(), 2u);
  EXPECT_DOUBLE_EQ(cells[0].rate, 0.8);
  EXPECT_NEAR(cells[0].wilson_lo, 0.490, 0.002);
  EXPECT_NEAR(cells[0].wilson_hi, 0.943, 0.002);
  const std::string md = MarkdownTable(cells);
  EXPECT_NE(md.find("| method | stack_d0 | coffee_d0 | mean |"), std::string::npos) << md;
  EXPECT_NE(md.find("| retry | 80 [49, 94] | 50 [24, 76] | 65.0 |"), std::string::npos) << md;
  EXPECT_NE(SummaryCsv(cells).find("stack_d0,retry,10,8,0.8000"), std::string::npos);
  const std::string png = TempPath("chart.png");
  ASSERT_TRUE(WriteBarChartPng(cells, "test", png).ok());
  cv::Mat img = cv::imread(png);
  EXPECT_FALSE(img.empty());
  EXPECT_EQ(WriteBarChartPng({}, "x", png).code(), absl::StatusCode::kInvalidArgument);
}

TEST(ReportTest, MethodsAreComparedTrialByTrial) {
  std::vector<EpisodeRow> rows;
  auto add = [&](const std::string& method, int trial, const std::string& outcome) {
    EpisodeRow r;
    r.task_id = "coffee_d0";
    r.method = method;
    r.trial = trial;
    r.outcome = outcome;
    rows.push_back(r);
  };
  // retry wins trials 0-3, oracle wins 0-3 and 4-6; trial 7 is an error for oracle (left out),
  // trial 8 has no oracle episode (left out).
  for (int t = 0; t < 9; ++t) add("retry", t, t < 4 ? "success" : "failure");
  for (int t = 0; t < 8; ++t) add("oracle", t, t < 7 ? "success" : "error");
  const std::vector<PairedComparison> pairs = ComparePaired(rows);
  ASSERT_EQ(pairs.size(), 1u);
  EXPECT_EQ(pairs[0].method_a, "retry");
  EXPECT_EQ(pairs[0].method_b, "oracle");
  EXPECT_EQ(pairs[0].trials, 7);
  EXPECT_EQ(pairs[0].only_a, 0);
  EXPECT_EQ(pairs[0].only_b, 3);
  EXPECT_DOUBLE_EQ(pairs[0].p_value, 0.25);  // 2 * (1/2)^3
  EXPECT_NE(MarkdownPaired(pairs).find("| coffee_d0 | retry | oracle | 7 | 0 | 3 | 0.25 |"), std::string::npos)
      << MarkdownPaired(pairs);
}

// One transition as the episode runner stores it (episode.cc); the report reads from, to, trigger
// and object.
std::string Transition(const std::string& from, const std::string& to, const std::string& trigger,
                       const std::string& object) {
  return absl::StrCat(R"({"from":")", from, R"(","to":")", to, R"(","trigger":")", trigger, R"(","object":")",
                      object, R"(","sim_step":0,"verdict":"","wall_s":0})");
}

EpisodeRow WithEvents(const std::string& method, int trial, const std::string& outcome,
                      const std::vector<std::string>& transitions) {
  EpisodeRow r;
  r.task_id = "coffee_d0";
  r.method = method;
  r.trial = trial;
  r.outcome = outcome;
  r.events_json = "[" + absl::StrJoin(transitions, ",") + "]";
  return r;
}

std::vector<std::string> Reset(const std::string& object, const std::string& ending) {
  return {Transition("TASK", "SWAP_TO_RESET", "ood_confirmed", object),
          Transition("SWAP_TO_RESET", "RESET", "swap_done", object),
          Transition("RESET", "SWAP_TO_TASK", ending, object), Transition("SWAP_TO_TASK", "TASK", "swap_done", object)};
}

std::vector<std::string> Concat(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

TEST(ReportTest, ResetsAreCountedPerSkillAndByHowTheyEnded) {
  const std::string begin = Transition("START", "TASK", "begin", "");
  std::vector<EpisodeRow> rows = {
      // two pod resets in one won episode: one ran out its budget, one ended by the skill's success
      WithEvents("oracle", 0, "success",
                 Concat(Concat({begin}, Reset("coffee_pod", "reset_budget_spent")), Reset("coffee_pod", "scene_valid"))),
      // a lid reset and a pod reset cut short by the horizon, in a lost episode
      WithEvents("oracle", 1, "failure",
                 Concat(Concat({begin}, Reset("coffee_machine_lid", "scene_valid")),
                        {Transition("TASK", "SWAP_TO_RESET", "ood_confirmed", "coffee_pod"),
                         Transition("SWAP_TO_RESET", "RESET", "swap_done", "coffee_pod"),
                         Transition("RESET", "FAILURE", "horizon", "coffee_pod")})),
      WithEvents("retry", 0, "success", {begin}),                  // no reset
      WithEvents("oracle", 2, "error", {"not json"}),              // errors add nothing
  };
  absl::StatusOr<std::vector<ResetSummary>> resets = SummarizeResets(rows);
  ASSERT_TRUE(resets.ok()) << resets.status();
  ASSERT_EQ(resets->size(), 2u);
  const ResetSummary& pod = (*resets)[0];
  EXPECT_EQ(pod.object, "coffee_pod");
  EXPECT_EQ(pod.method, "oracle");
  EXPECT_EQ(pod.started, 3);
  EXPECT_EQ(pod.ended_by_success, 1);
  EXPECT_EQ(pod.ended_by_budget, 1);
  EXPECT_EQ(pod.episodes, 2);
  EXPECT_EQ(pod.episodes_won, 1);
  const ResetSummary& lid = (*resets)[1];
  EXPECT_EQ(lid.object, "coffee_machine_lid");
  EXPECT_EQ(lid.started, 1);
  EXPECT_EQ(lid.ended_by_success, 1);
  EXPECT_EQ(lid.episodes, 1);
  EXPECT_EQ(lid.episodes_won, 0);
  EXPECT_NE(MarkdownResets(*resets).find("| coffee_d0 | oracle | coffee_pod | 3 | 1 | 1 | 2 | 1 |"), std::string::npos)
      << MarkdownResets(*resets);
}

TEST(ReportTest, ResetsOfUnreadableEventsAreRejectedNamingTheEpisode) {
  absl::StatusOr<std::vector<ResetSummary>> not_json = SummarizeResets({WithEvents("oracle", 3, "failure", {"{"})});
  EXPECT_EQ(not_json.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(not_json.status().message(), ::testing::HasSubstr("coffee_d0 oracle trial 3"));
  absl::StatusOr<std::vector<ResetSummary>> no_trigger =
      SummarizeResets({WithEvents("oracle", 4, "failure", {R"({"from":"TASK","to":"SWAP_TO_RESET","object":"x"})"})});
  EXPECT_EQ(no_trigger.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(no_trigger.status().message(), ::testing::HasSubstr("\"trigger\" in transition 0"));
}

}  // namespace
}  // namespace flare::orch
