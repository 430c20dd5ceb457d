// The labels file `flare arbiter-eval` scores, and the episode files it reads (core/arbiter/episode_io.h).
#include <filesystem>
#include <fstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "core/arbiter/episode_io.h"

namespace flare::arbiter {
namespace {

using ::testing::HasSubstr;

std::string WriteLines(const std::string& name, const std::string& text) {
  const std::string path = (std::filesystem::temp_directory_path() / name).string();
  std::ofstream(path) << text;
  return path;
}

constexpr char kRetry[] =
    R"({"episode_id":"a","task_id":"coffee_d0","episode":"episodes/a.json",)"
    R"("label":{"recovery_strategy":"retry","reset_object":null,"failure_timestep":200}})";
constexpr char kReset[] =
    R"({"episode_id":"b","task_id":"coffee_d0","episode":"episodes/b.json",)"
    R"("label":{"recovery_strategy":"reset","reset_object":"coffee_pod","failure_timestep":60}})";
constexpr char kOutOfReach[] =
    R"({"episode_id":"c","task_id":"coffee_d0","episode":"episodes/c.json",)"
    R"("label":{"recovery_strategy":"unrecoverable","reset_object":"coffee_pod","failure_timestep":80},)"
    R"("fault":{"labelled_by":"hand"}})";

TEST(LabelsTest, ReadsRetryResetAndUnrecoverableLabels) {
  const std::string path =
      WriteLines("flare_labels_ok.jsonl", std::string(kRetry) + "\n" + kReset + "\n" + kOutOfReach + "\n");
  auto labels = ReadLabels(path);
  ASSERT_TRUE(labels.ok()) << labels.status();
  ASSERT_EQ(labels->size(), 3u);
  EXPECT_EQ((*labels)[0].recovery_strategy, RecoveryStrategy::kRetry);
  EXPECT_FALSE((*labels)[0].unrecoverable);
  EXPECT_EQ((*labels)[1].recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ((*labels)[1].reset_object, "coffee_pod");
  EXPECT_EQ((*labels)[1].failure_timestep, 60);
  EXPECT_TRUE((*labels)[2].unrecoverable);
  EXPECT_EQ((*labels)[2].recovery_strategy, RecoveryStrategy::kUnspecified);
  EXPECT_EQ((*labels)[2].episode_path,
            (std::filesystem::path(path).parent_path() / "episodes/c.json").string());
}

TEST(LabelsTest, AnUnknownStrategyIsRejectedWithTheLineAndTheAllowedValues) {
  std::string bad = kRetry;
  bad.replace(bad.find("\"retry\""), 7, "\"toss\"");
  auto labels = ReadLabels(WriteLines("flare_labels_bad.jsonl", std::string(kReset) + "\n" + bad + "\n"));
  EXPECT_EQ(labels.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(labels.status().message(), HasSubstr(":2"));
  EXPECT_THAT(labels.status().message(), HasSubstr("\"toss\"; it must be \"retry\", \"reset\" or \"unrecoverable\""));
}

TEST(LabelsTest, AResetLabelWithoutItsObjectIsRejected) {
  std::string bad = kReset;
  bad.replace(bad.find("\"coffee_pod\""), 12, "null");
  auto labels = ReadLabels(WriteLines("flare_labels_noobj.jsonl", bad + "\n"));
  EXPECT_EQ(labels.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(labels.status().message(), HasSubstr("label.reset_object is required"));
}

// An episode file keeps each frame's loose moving objects, which the oracle's analysis reads.
TEST(EpisodeFileTest, KeepsTheMovingObjectsOfEachFrame) {
  Episode e;
  e.episode_id = "m";
  e.task.task_id = "coffee_d0";
  for (int step : {0, 5}) {
    Frame f;
    f.step = step;
    f.privileged = PrivilegedSnapshot{};
    f.privileged->ood_predicates = {{"pod_toppled", step == 5}};
    if (step == 0) f.privileged->moving_objects = {"coffee_pod"};
    e.frames.push_back(f);
  }
  const std::string path = (std::filesystem::temp_directory_path() / "flare_episode_moving.json").string();
  ASSERT_TRUE(WriteEpisodeFile(e, path).ok());
  auto back = ReadEpisodeFile(path);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->frames.size(), 2u);
  EXPECT_THAT(back->frames[0].privileged->moving_objects, ::testing::ElementsAre("coffee_pod"));
  EXPECT_TRUE(back->frames[1].privileged->moving_objects.empty());
  EXPECT_TRUE(back->frames[1].privileged->ood_predicates.at("pod_toppled"));
}

TEST(EpisodeFileTest, AMovingObjectsFieldThatIsNoListOfNamesIsRejected) {
  const std::string path = WriteLines(
      "flare_episode_bad_moving.json",
      R"({"task_id":"coffee_d0","frames":[{"step":0,"privileged":{"ood_predicates":{},"moving_objects":3}}]})");
  auto e = ReadEpisodeFile(path);
  EXPECT_EQ(e.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(e.status().message(), HasSubstr("frames[0]"));
  EXPECT_THAT(e.status().message(), HasSubstr("\"privileged\""));
}

}  // namespace
}  // namespace flare::arbiter
