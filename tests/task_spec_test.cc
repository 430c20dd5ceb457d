#include "core/sim/task_spec.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace flare::sim {
namespace {

using ::testing::HasSubstr;

constexpr const char* kValid = R"({
  "id": "t", "kind": "stack", "instruction": "stack",
  "placement": [{"object": "cubeA", "x_m": [-0.1, 0.1], "y_m": 0.0, "yaw_rad": [0, 1]}],
  "subtasks": [{"object": "cubeA", "term_signal": "grasp"}, {"object": "cubeB"}]
})";

TEST(TaskSpecTest, ParsesAValidFile) {
  auto spec = ParseTaskSpec(kValid, "t.json");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->kind, TaskKind::kStack);
  ASSERT_EQ(spec->placement.size(), 1u);
  EXPECT_DOUBLE_EQ(spec->placement[0].x_min_m, -0.1);
  EXPECT_DOUBLE_EQ(spec->placement[0].y_min_m, 0.0);
  EXPECT_DOUBLE_EQ(spec->placement[0].y_max_m, 0.0);
  EXPECT_EQ(spec->horizon_steps, 500);
}

TEST(TaskSpecTest, RejectsBrokenJson) {
  auto spec = ParseTaskSpec("{ not json", "bad.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("bad.json: not valid JSON"));
}

TEST(TaskSpecTest, RejectsUnknownKindNamingTheField) {
  std::string text = kValid;
  text.replace(text.find("\"stack\""), 7, "\"juggle\"");
  auto spec = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("field 'kind': unknown kind 'juggle'"));
}

TEST(TaskSpecTest, RejectsInvertedRange) {
  std::string text = kValid;
  text.replace(text.find("[-0.1, 0.1]"), 11, "[0.1, -0.1]");
  auto spec = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("placement[cubeA].x_m"));
}

TEST(TaskSpecTest, RejectsPlacementOffTheTable) {
  std::string text = kValid;
  text.replace(text.find("[-0.1, 0.1]"), 11, "[-0.1, 0.9]");
  auto spec = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("0.8 x 0.8 m table"));
}

TEST(TaskSpecTest, RejectsMissingTerminationSignalBeforeTheLastSubtask) {
  std::string text = kValid;
  text.replace(text.find(", \"term_signal\": \"grasp\""), 24, "");
  auto spec = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("subtasks[0].term_signal"));
}

TEST(TaskSpecTest, ReadsAndChecksASubtaskObjectsYawSymmetry) {
  std::string text = kValid;
  const size_t at = text.find("\"term_signal\": \"grasp\"");
  text.insert(at, "\"yaw_symmetry_rad\": 1.5707963, ");
  auto spec = ParseTaskSpec(text, "t.json");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_DOUBLE_EQ(spec->subtasks[0].yaw_symmetry_rad, 1.5707963);
  EXPECT_DOUBLE_EQ(spec->subtasks[1].yaw_symmetry_rad, 0.0);
  text.replace(text.find("1.5707963"), 9, "-1");
  auto bad = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("subtasks[0].yaw_symmetry_rad"));
}

TEST(TaskSpecTest, ReadsAndChecksAResetSkillsHandStartShare) {
  std::string text = R"({
  "id": "t", "kind": "stack", "instruction": "stack",
  "placement": [{"object": "cubeA", "x_m": [-0.1, 0.1], "y_m": 0.0, "yaw_rad": [0, 1]}],
  "subtasks": [{"object": "cubeA", "term_signal": "grasp"}, {"object": "cubeB"}],
  "reset_skills": [{"object": "cubeA", "instruction": "reset", "ood_predicates": []},
                   {"object": "cubeB", "instruction": "reset", "ood_predicates": [], "hand_start_prob": 0.25}]
})";
  auto spec = ParseTaskSpec(text, "t.json");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_DOUBLE_EQ(spec->reset_skills[0].hand_start_prob, 0.0);
  EXPECT_DOUBLE_EQ(spec->reset_skills[1].hand_start_prob, 0.25);
  text.replace(text.find("0.25"), 4, "1.5");
  auto bad = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("reset_skills[cubeB].hand_start_prob': must be in [0, 1]"));
}

TEST(TaskSpecTest, ReadsAndChecksAResetSkillsHomeTolerance) {
  std::string text = R"({
  "id": "t", "kind": "stack", "instruction": "stack",
  "placement": [{"object": "cubeA", "x_m": [-0.1, 0.1], "y_m": 0.0, "yaw_rad": [0, 1]}],
  "subtasks": [{"object": "cubeA", "term_signal": "grasp"}, {"object": "cubeB"}],
  "reset_skills": [{"object": "cubeA", "instruction": "reset", "ood_predicates": []},
                   {"object": "cubeB", "instruction": "reset", "ood_predicates": [], "hand_home_tol_m": 0.03}]
})";
  auto spec = ParseTaskSpec(text, "t.json");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_DOUBLE_EQ(spec->reset_skills[0].hand_home_tol_m, 0.0);
  EXPECT_DOUBLE_EQ(spec->reset_skills[1].hand_home_tol_m, 0.03);
  text.replace(text.find("0.03}"), 4, "-0.1");
  auto bad = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("reset_skills[cubeB].hand_home_tol_m': must be in [0, 0.2]"));
}

TEST(TaskSpecTest, ChecksAResetSkillsGroupPlacement) {
  const std::string text = R"({
  "id": "t", "kind": "stack", "instruction": "stack",
  "placement": [{"object": "cubeA", "x_m": [-0.1, 0.1], "y_m": 0.0, "yaw_rad": [0, 1]}],
  "subtasks": [{"object": "cubeA", "term_signal": "grasp"}, {"object": "cubeB"}],
  "reset_skills": [{"object": "cubeA", "instruction": "reset", "ood_predicates": [], "group_placement": "PLACE"}]
})";
  auto with = [&](const std::string& v) {
    std::string t = text;
    t.replace(t.find("PLACE"), 5, v);
    return ParseTaskSpec(t, "t.json");
  };
  ASSERT_TRUE(with("task_range").ok());
  EXPECT_EQ(with("task_range")->reset_skills[0].group_placement, "task_range");
  auto bad = with("anywhere");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("group_placement': expected 'random' or 'task_range', got 'anywhere'"));
  std::string no_range = text;
  no_range.replace(no_range.find("\"object\": \"cubeA\", \"instruction\""), 17, "\"object\": \"cubeB\"");
  no_range.replace(no_range.find("PLACE"), 5, "task_range");
  auto unplaced = ParseTaskSpec(no_range, "t.json");
  EXPECT_EQ(unplaced.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(unplaced.status().message(), HasSubstr("needs a placement range for the anchor 'cubeB'"));
}

TEST(TaskSpecTest, UnknownTaskIsNotFoundAndListsKnownIds) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), "no_such_task");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(spec.status().message(), HasSubstr("unknown task 'no_such_task'"));
  EXPECT_THAT(spec.status().message(), HasSubstr("stack_d0"));
}

TEST(TaskSpecTest, ShippedConfigsAreTheNineTasks) {
  auto ids = ListTaskIds(DefaultTaskConfigDir());
  ASSERT_TRUE(ids.ok());
  EXPECT_THAT(*ids, ::testing::ElementsAre("coffee_d0", "coffee_d1", "stack_d0", "stack_d1", "stack_three_d0",
                                           "stack_three_d1", "threading_d0", "three_piece_assembly_d0",
                                           "three_piece_assembly_d1"));
  for (const auto& id : *ids) {
    auto spec = LoadTaskSpec(DefaultTaskConfigDir(), id);
    EXPECT_TRUE(spec.ok()) << id << ": " << spec.status();
  }
}

TEST(TaskSpecTest, ExpertSettleBeforeReleaseIsOffByDefaultAndMustBeABoolean) {
  EXPECT_FALSE(ParseTaskSpec(kValid, "t.json")->expert_settle_before_release);
  std::string text = kValid;
  text.replace(text.find("\"instruction\""), 0, "\"expert_settle_before_release\": true, ");
  auto spec = ParseTaskSpec(text, "t.json");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_TRUE(spec->expert_settle_before_release);
  text.replace(text.find("true"), 4, "1");
  spec = ParseTaskSpec(text, "t.json");
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(), HasSubstr("expert_settle_before_release"));
}

}  // namespace
}  // namespace flare::sim
