// Reply extraction, validation and multiple-choice parsing on the shapes real models produce.
#include "core/arbiter/parse.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace flare::arbiter {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

AnalysisConstraints CoffeeConstraints() {
  AnalysisConstraints c;
  c.resettable_objects = {"coffee_machine_lid", "coffee_pod"};
  c.known_objects = {"coffee_machine", "coffee_machine_lid", "coffee_pod"};
  c.num_steps = 200;
  return c;
}

constexpr char kValid[] =
    R"({"failure_reason": "pod toppled", "recovery_strategy": "reset", "reset_object": "coffee_pod",
        "error_group": ["coffee_pod"], "failure_timestep": 57, "failure_description": "it fell {over}",
        "confidence": 0.8})";

TEST(ExtractJsonObject, TakesTheFencedBlock) {
  const std::string reply = std::string("Here you go:\n```json\n") + kValid + "\n```\nHope that helps {sic}.";
  auto object = ExtractJsonObject(reply);
  ASSERT_TRUE(object.ok()) << object.status();
  EXPECT_EQ(*object, kValid);
}

TEST(ExtractJsonObject, SkipsProseBeforeAndAfter) {
  const std::string reply = std::string("I looked at the frames. ") + kValid + " That is my answer.";
  auto object = ExtractJsonObject(reply);
  ASSERT_TRUE(object.ok()) << object.status();
  EXPECT_EQ(*object, kValid);
}

TEST(ExtractJsonObject, FenceMarkersCountOnlyAtLineStart) {
  // The ``` inside a string is not a fence; the object is still found whole.
  const std::string reply = R"(Answer: {"failure_description": "see ```code``` {x}", "a": 1} done)";
  auto object = ExtractJsonObject(reply);
  ASSERT_TRUE(object.ok()) << object.status();
  EXPECT_EQ(*object, R"({"failure_description": "see ```code``` {x}", "a": 1})");
}

TEST(ExtractJsonObject, BracesInsideStringsAndEscapedQuotes) {
  const std::string reply = R"({"a": "}\"{", "b": {"c": "}"}} tail })";
  auto object = ExtractJsonObject(reply);
  ASSERT_TRUE(object.ok()) << object.status();
  EXPECT_EQ(*object, R"({"a": "}\"{", "b": {"c": "}"}})");
}

TEST(ExtractJsonObject, TruncatedReplyIsRejected) {
  auto object = ExtractJsonObject("```json\n{\"failure_reason\": \"pod to");
  ASSERT_EQ(object.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(object.status().message(), HasSubstr("truncated"));
}

TEST(ExtractJsonObject, NoObjectIsRejected) {
  auto object = ExtractJsonObject("I cannot tell from these frames.");
  ASSERT_EQ(object.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(object.status().message(), HasSubstr("no JSON object"));
}

TEST(ParseFailureAnalysis, AcceptsAValidResetAnswer) {
  auto a = ParseFailureAnalysis(kValid, CoffeeConstraints());
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_THAT(a->error_group, ElementsAre("coffee_pod"));
  EXPECT_EQ(a->failure_timestep, 57);
  EXPECT_DOUBLE_EQ(a->confidence, 0.8);
  EXPECT_EQ(a->failure_reason, "pod toppled");
}

TEST(ParseFailureAnalysis, CanonicalisesCaseOfEnumsAndNames) {
  auto a = ParseFailureAnalysis(
      R"({"recovery_strategy": " RESET", "reset_object": "Coffee_Pod", "error_group": ["COFFEE_POD", "coffee_machine"],
          "failure_timestep": 3.0, "confidence": 1})",
      CoffeeConstraints());
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_THAT(a->error_group, ElementsAre("coffee_pod", "coffee_machine"));
  EXPECT_EQ(a->failure_timestep, 3);
}

TEST(ParseFailureAnalysis, RetryWithNullObject) {
  auto a = ParseFailureAnalysis(
      R"({"recovery_strategy": "retry", "reset_object": null, "error_group": [], "failure_timestep": 0, "confidence": 0.5})",
      CoffeeConstraints());
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kRetry);
  EXPECT_EQ(a->reset_object, "");
}

struct BadCase {
  const char* name;
  const char* json;
  const char* message;
};

class ParseFailureAnalysisRejects : public ::testing::TestWithParam<BadCase> {};

TEST_P(ParseFailureAnalysisRejects, NamesTheBrokenRule) {
  auto a = ParseFailureAnalysis(GetParam().json, CoffeeConstraints());
  ASSERT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument) << a.status();
  EXPECT_THAT(a.status().message(), HasSubstr(GetParam().message));
}

INSTANTIATE_TEST_SUITE_P(
    Cases, ParseFailureAnalysisRejects,
    ::testing::Values(
        BadCase{"InvalidEnum",
                R"({"recovery_strategy": "OOD-Reset_Required", "reset_object": "coffee_pod", "failure_timestep": 1, "confidence": 1})",
                "it must be \"retry\" or \"reset\""},
        BadCase{"ObjectOutsideList",
                R"({"recovery_strategy": "reset", "reset_object": "cup", "failure_timestep": 1, "confidence": 1})",
                "\"cup\" is not a resettable object"},
        BadCase{"NonResettableObject",
                R"({"recovery_strategy": "reset", "reset_object": "coffee_machine", "failure_timestep": 1, "confidence": 1})",
                "\"coffee_machine\" is not a resettable object"},
        BadCase{"ObjectNotInGroup",
                R"({"recovery_strategy": "reset", "reset_object": "coffee_pod", "error_group": ["coffee_machine"],
                    "failure_timestep": 1, "confidence": 1})",
                "not in error_group"},
        BadCase{"UnknownGroupMember",
                R"({"recovery_strategy": "reset", "reset_object": "coffee_pod", "error_group": ["coffee_pod", "mug"],
                    "failure_timestep": 1, "confidence": 1})",
                "\"mug\", which is not an object of this task"},
        BadCase{"ObjectWithRetry",
                R"({"recovery_strategy": "retry", "reset_object": "coffee_pod", "failure_timestep": 1, "confidence": 1})",
                "it must be null"},
        BadCase{"ResetWithoutObject",
                R"({"recovery_strategy": "reset", "reset_object": null, "failure_timestep": 1, "confidence": 1})",
                "reset_object is null or missing"},
        BadCase{"TimestepPastEnd",
                R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 200, "confidence": 1})",
                "outside the episode [0, 199]"},
        BadCase{"NegativeTimestep",
                R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": -1, "confidence": 1})",
                "outside the episode"},
        BadCase{"FractionalTimestep",
                R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 2.5, "confidence": 1})",
                "must be an integer"},
        BadCase{"TimestepAsText",
                R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": "00:03", "confidence": 1})",
                "must be an integer"},
        BadCase{"MissingTimestep", R"({"recovery_strategy": "retry", "reset_object": null, "confidence": 1})",
                "\"failure_timestep\" is missing"},
        BadCase{"ConfidenceAboveOne",
                R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 1, "confidence": 1.5})",
                "outside [0, 1]"},
        BadCase{"ConfidenceMissing", R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 1})",
                "confidence must be a number"},
        BadCase{"MissingStrategy", R"({"reset_object": null, "failure_timestep": 1, "confidence": 1})",
                "\"recovery_strategy\" is missing"},
        BadCase{"NotJson", R"({"recovery_strategy": retry})", "does not parse"}),
    [](const ::testing::TestParamInfo<BadCase>& info) { return info.param.name; });

TEST(ParseAnalysisReply, ExtractsThenValidates) {
  auto a = ParseAnalysisReply(std::string("Sure!\n```\n") + kValid + "\n```", CoffeeConstraints());
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->reset_object, "coffee_pod");
}

const std::vector<std::string> kLetters = {"A", "B", "C"};

TEST(ParseChoice, PlainSentence) { EXPECT_EQ(ParseChoice("The pod fell over. The answer is B.", kLetters).value(), "B"); }
TEST(ParseChoice, BoldAndBrackets) {
  EXPECT_EQ(ParseChoice("The answer is **(c)**", kLetters).value(), "C");
  EXPECT_EQ(ParseChoice("Answer: [B]", kLetters).value(), "B");
  EXPECT_EQ(ParseChoice("**Answer:** option A", kLetters).value(), "A");
}
TEST(ParseChoice, TakesTheLastAnswerPhrase) {
  EXPECT_EQ(ParseChoice("An answer is hard to give at first. Looking again, the answer is C.", kLetters).value(), "C");
}
TEST(ParseChoice, BareLetter) { EXPECT_EQ(ParseChoice("  **b**\n", kLetters).value(), "B"); }
TEST(ParseChoice, LetterOutsideTheOptionsIsRejected) {
  auto c = ParseChoice("The answer is D.", kLetters);
  ASSERT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(c.status().message(), HasSubstr("\"D\", which is not an option"));
}
TEST(ParseChoice, NoLetterIsRejected) {
  auto c = ParseChoice("The scene looks fine to me.", kLetters);
  ASSERT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(c.status().message(), HasSubstr("no answer letter"));
}
TEST(ParseChoice, WordAfterAnswerIsNotALetter) {
  auto c = ParseChoice("The answer is unclear.", kLetters);
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::arbiter
