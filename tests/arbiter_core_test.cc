// Arbiter helpers: keyframe sampling and JPEG, prompt configs, voting, hysteresis, backoff and
// Retry-After parsing.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <random>

#include <nlohmann/json.hpp>

#include "core/arbiter/arbiter.h"
#include "core/arbiter/decision.h"
#include "core/arbiter/http_client.h"
#include "core/arbiter/media.h"
#include "core/arbiter/prompts.h"
#include "core/common/paths.h"

namespace flare::arbiter {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

std::vector<Frame> Frames(int count) {
  std::vector<Frame> frames(count);
  for (int i = 0; i < count; ++i) {
    frames[i].step = i;
    frames[i].time_s = i * 0.05;
  }
  return frames;
}

TEST(SampleKeyframes, SpacesByFpsAndKeepsTheLast) {
  KeyframeOptions o;
  o.fps = 2.0;  // every 10 steps at 20 Hz
  o.max_frames = 100;
  EXPECT_THAT(SampleKeyframes(Frames(35), o), ElementsAre(0, 10, 20, 30, 34));
}

TEST(SampleKeyframes, ThinsToMaxFrames) {
  KeyframeOptions o;
  o.fps = 0;
  o.max_frames = 4;
  EXPECT_THAT(SampleKeyframes(Frames(100), o), ElementsAre(0, 33, 66, 99));
  o.max_frames = 1;
  EXPECT_THAT(SampleKeyframes(Frames(100), o), ElementsAre(99));
}

TEST(Jpeg, RoundTripsWithinCompressionError) {
  sim::Image im;
  im.width_px = 32;
  im.height_px = 24;
  for (int y = 0; y < 24; ++y)
    for (int x = 0; x < 32; ++x) {
      im.rgb.push_back(static_cast<uint8_t>(x * 8));
      im.rgb.push_back(static_cast<uint8_t>(y * 10));
      im.rgb.push_back(128);
    }
  auto jpeg = EncodeJpeg(im, 95);
  ASSERT_TRUE(jpeg.ok()) << jpeg.status();
  auto back = DecodeJpeg(*jpeg);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->width_px, 32);
  ASSERT_EQ(back->height_px, 24);
  double err = 0;
  for (size_t i = 0; i < im.rgb.size(); ++i) err += std::abs(int(im.rgb[i]) - int(back->rgb[i]));
  EXPECT_LT(err / im.rgb.size(), 4.0);
}

TEST(Jpeg, RejectsWrongBufferAndNonJpeg) {
  sim::Image im;
  im.width_px = 4;
  im.height_px = 4;
  im.rgb.resize(10);
  EXPECT_THAT(EncodeJpeg(im, 80).status().message(), HasSubstr("holds 10 bytes, expected 3 x 4 x 4"));
  EXPECT_EQ(DecodeJpeg("GIF89a").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(DecodeJpeg(std::string("\xFF\xD8\xFF\xE0garbage", 11)).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(PromptConfig, EveryTaskLoadsAndRenders) {
  auto catalog = TaskCatalog::Load();
  ASSERT_TRUE(catalog.ok()) << catalog.status();
  EXPECT_EQ((*catalog)->task_ids().size(), 9u);
  for (const std::string& id : (*catalog)->task_ids()) {
    const auto& entry = *(*catalog)->Find(id).value();
    const TaskContext task = ContextFromSpec(entry.spec);
    auto analysis = RenderAnalysisPrompt(entry.prompts, task, {3, {0, 10, 20}, 21, 2.0});
    ASSERT_TRUE(analysis.ok()) << id << ": " << analysis.status();
    EXPECT_THAT(*analysis, HasSubstr(entry.spec.instruction)) << id;
    EXPECT_THAT(*analysis, HasSubstr("control steps 0, 10, 20")) << id;
    EXPECT_THAT(*analysis, HasSubstr("\"recovery_strategy\"")) << id;
    EXPECT_EQ(analysis->find("{{"), std::string::npos) << id;
    MonitorWindow w;
    w.task = task;
    w.frames = Frames(2);
    auto options = MonitorOptions(entry.prompts, task, "");
    EXPECT_EQ(options.size(), entry.spec.reset_skills.size() + 1) << id;
    auto monitor = RenderMonitorPrompt(entry.prompts, w, options);
    ASSERT_TRUE(monitor.ok()) << id << ": " << monitor.status();
    EXPECT_THAT(*monitor, HasSubstr("The answer is X.")) << id;
    EXPECT_EQ(monitor->find("{{"), std::string::npos) << id;
  }
}

std::string MinimalConfig(const std::string& patch_key, const std::string& patch_value) {
  nlohmann::json j = {
      {"task_kind", "coffee"},
      {"objects", {{"coffee_pod", "pod"}, {"coffee_machine", "machine"}}},
      {"reset_order", {"coffee_pod"}},
      {"predicates", {{"pod_toppled", {{"reason", "toppled"}, {"error_group", {"coffee_pod"}}}}}},
      {"analysis",
       {{"background", "b {{instruction}}"}, {"objects", "o"}, {"error_group", "e"}, {"blocking_rule", "r"},
        {"tasks", {"t"}}, {"output", "j"}}},
      {"monitor",
       {{"background", "m"}, {"steps", {"s"}}, {"valid_option", "v"}, {"reset_done_option", "d"},
        {"reset_options", {{"coffee_pod", "p"}}}, {"answer_sentence", "one of {{letters}}"}}}};
  if (!patch_key.empty()) {
    nlohmann::json::json_pointer ptr(patch_key);
    j[ptr] = nlohmann::json::parse(patch_value);
  }
  return j.dump();
}

TEST(PromptConfig, MinimalConfigParses) { EXPECT_TRUE(ParsePromptConfig(MinimalConfig("", ""), "c.json").ok()); }

TEST(PromptConfig, UnknownVariableNamesFileAndField) {
  auto c = ParsePromptConfig(MinimalConfig("/analysis/background", "\"{{objects_lst}}\""), "c.json");
  ASSERT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(c.status().message(), HasSubstr("c.json: field \"analysis.background\" uses the unknown variable {{objects_lst}}"));
}

TEST(PromptConfig, ResetOrderMustNameAnObject) {
  auto c = ParsePromptConfig(MinimalConfig("/reset_order", "[\"lid\"]"), "c.json");
  EXPECT_THAT(c.status().message(), HasSubstr("\"reset_order\" names \"lid\""));
}

TEST(PromptConfig, AnswerSentenceNeedsTheLetters) {
  auto c = ParsePromptConfig(MinimalConfig("/monitor/answer_sentence", "\"Answer now.\""), "c.json");
  EXPECT_THAT(c.status().message(), HasSubstr("must contain {{letters}}"));
}

TEST(PromptConfig, MissingSectionIsNamed) {
  std::string text = MinimalConfig("", "");
  nlohmann::json j = nlohmann::json::parse(text);
  j["analysis"].erase("blocking_rule");
  auto c = ParsePromptConfig(j.dump(), "c.json");
  EXPECT_THAT(c.status().message(), HasSubstr("\"analysis.blocking_rule\" is missing"));
}

TEST(PromptConfig, APredicatesRecoveryIsRetryOrReset) {
  auto retry = ParsePromptConfig(MinimalConfig("/predicates/pod_toppled/recovery", "\"retry\""), "c.json");
  ASSERT_TRUE(retry.ok()) << retry.status();
  EXPECT_TRUE(retry->predicates.at("pod_toppled").task_recovers);
  auto plain = ParsePromptConfig(MinimalConfig("", ""), "c.json");
  EXPECT_FALSE(plain->predicates.at("pod_toppled").task_recovers);
  auto bad = ParsePromptConfig(MinimalConfig("/predicates/pod_toppled/recovery", "\"pray\""), "c.json");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("\"predicates.pod_toppled.recovery\" must be \"retry\" or \"reset\""));
}

TEST(PromptConfig, UnknownTopLevelField) {
  auto c = ParsePromptConfig(MinimalConfig("/prompt", "\"x\""), "c.json");
  EXPECT_THAT(c.status().message(), HasSubstr("\"prompt\" is not a known field"));
}

FailureAnalysis Sample(RecoveryStrategy s, std::string object, int step, double confidence) {
  FailureAnalysis a;
  a.recovery_strategy = s;
  a.reset_object = std::move(object);
  a.failure_timestep = step;
  a.confidence = confidence;
  a.model_calls = 1;
  return a;
}

TEST(VoteAnalyses, MajorityWithMedianTimestep) {
  const auto v = VoteAnalyses({Sample(RecoveryStrategy::kReset, "coffee_pod", 50, 1.0),
                               Sample(RecoveryStrategy::kRetry, "", 10, 1.0),
                               Sample(RecoveryStrategy::kReset, "coffee_pod", 30, 0.5),
                               Sample(RecoveryStrategy::kReset, "coffee_pod", 40, 0.9)});
  EXPECT_EQ(v.recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(v.failure_timestep, 40);
  EXPECT_NEAR(v.confidence, 0.8 * 3 / 4, 1e-12);
  EXPECT_EQ(v.model_calls, 4);
}

TEST(VoteAnalyses, TieIsUndecided) {
  const auto v = VoteAnalyses({Sample(RecoveryStrategy::kReset, "coffee_pod", 5, 1), Sample(RecoveryStrategy::kRetry, "", 5, 1)});
  EXPECT_EQ(v.recovery_strategy, RecoveryStrategy::kUndecided);
  EXPECT_THAT(v.undecided_reason, HasSubstr("tied"));
}

TEST(VoteAnalyses, UndecidedSamplesDoNotVote) {
  const auto v = VoteAnalyses({Sample(RecoveryStrategy::kUndecided, "", -1, 0), Sample(RecoveryStrategy::kUndecided, "", -1, 0),
                               Sample(RecoveryStrategy::kRetry, "", 7, 0.6)});
  EXPECT_EQ(v.recovery_strategy, RecoveryStrategy::kRetry);
  EXPECT_NEAR(v.confidence, 0.6 / 3, 1e-12);
}

Verdict V(std::string option, std::string skill, bool undecided = false) {
  Verdict v;
  v.option = std::move(option);
  v.reset_skill = std::move(skill);
  v.scene_valid = v.reset_skill.empty() && !undecided;
  v.undecided = undecided;
  return v;
}

TEST(VoteVerdicts, MajorityLetter) {
  const auto v = VoteVerdicts({V("B", "lid"), V("C", "pod"), V("B", "lid")});
  EXPECT_EQ(v.option, "B");
  EXPECT_NEAR(v.confidence, 2.0 / 3, 1e-12);
  EXPECT_TRUE(VoteVerdicts({V("B", "lid"), V("C", "pod")}).undecided);
}

TEST(KOfNTrigger, ConsecutiveAndWindowed) {
  auto consecutive = KOfNTrigger::Create(3, 3).value();
  EXPECT_FALSE(consecutive.Update(true));
  EXPECT_FALSE(consecutive.Update(true));
  EXPECT_TRUE(consecutive.Update(true));
  EXPECT_FALSE(consecutive.Update(false));
  auto windowed = KOfNTrigger::Create(2, 4).value();
  EXPECT_FALSE(windowed.Update(true));
  EXPECT_FALSE(windowed.Update(false));
  EXPECT_TRUE(windowed.Update(true));
  EXPECT_TRUE(windowed.Update(false));   // still 2 of the last 4
  EXPECT_FALSE(windowed.Update(false));  // the first true left the window
  EXPECT_EQ(KOfNTrigger::Create(3, 2).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(VerdictHysteresis, ConfirmsTheSameSkillOnlyAndSkipsUndecided) {
  auto h = VerdictHysteresis::Create(2, 3).value();
  EXPECT_FALSE(h.Update(V("B", "lid")).reset_confirmed);
  EXPECT_FALSE(h.Update(V("", "", true)).reset_confirmed);  // skipped
  EXPECT_FALSE(h.Update(V("C", "pod")).reset_confirmed);    // a different skill does not add up
  const auto d = h.Update(V("B", "lid"));
  EXPECT_TRUE(d.reset_confirmed);
  EXPECT_EQ(d.reset_skill, "lid");
  EXPECT_FALSE(h.Update(V("A", "")).valid_confirmed);
  EXPECT_TRUE(h.Update(V("A", "")).valid_confirmed);
}

TEST(Backoff, GrowsAndStaysInsideTheJitterBand) {
  HttpRetryPolicy p;
  p.initial_backoff_s = 0.5;
  p.backoff_multiplier = 2;
  p.max_backoff_s = 3;
  p.jitter_fraction = 0.2;
  std::mt19937_64 rng(5);
  for (int i = 0; i < 50; ++i) {
    const double d1 = BackoffDelay_s(p, 1, rng), d3 = BackoffDelay_s(p, 3, rng), d9 = BackoffDelay_s(p, 9, rng);
    EXPECT_GE(d1, 0.4);
    EXPECT_LE(d1, 0.6);
    EXPECT_GE(d3, 1.6);
    EXPECT_LE(d3, 2.4);
    EXPECT_LE(d9, 3.6);  // capped at max_backoff_s before jitter
  }
}

TEST(RetryAfter, SecondsAndHttpDate) {
  const absl::Time now = absl::FromUnixSeconds(1700000000);  // Tue, 14 Nov 2023 22:13:20 GMT
  EXPECT_EQ(ParseRetryAfter_s("7", now).value(), 7.0);
  EXPECT_NEAR(ParseRetryAfter_s("Tue, 14 Nov 2023 22:13:30 GMT", now).value(), 10.0, 1e-9);
  EXPECT_FALSE(ParseRetryAfter_s("soon", now).has_value());
  EXPECT_FALSE(ParseRetryAfter_s("-3", now).has_value());
}

TEST(HttpClientOptions, RejectsNonsense) {
  HttpClientOptions o;
  o.retry.max_attempts = 0;
  EXPECT_THAT(ValidateHttpClientOptions(o).message(), HasSubstr("max_attempts 0"));
  o = HttpClientOptions();
  o.connect_timeout_s = 0;
  EXPECT_EQ(ValidateHttpClientOptions(o).code(), absl::StatusCode::kInvalidArgument);
}

TEST(RedactUrl, DropsTheQuery) { EXPECT_EQ(RedactUrl("https://h/v1/m:gen?key=SECRET"), "https://h/v1/m:gen"); }

}  // namespace
}  // namespace flare::arbiter
