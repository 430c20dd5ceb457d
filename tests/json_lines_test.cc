// ForEachJsonLine: every object line reaches the visitor with its file:line, blank lines are
// skipped, and a missing file, a line that is not an object, or the visitor's own error stop the
// read with their status.
#include "core/common/json_lines.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <vector>

namespace flare {
namespace {

using ::testing::HasSubstr;

std::string Write(const std::string& name, const std::string& text) {
  const std::string path = (std::filesystem::temp_directory_path() /
                            ("json_lines_test_" + std::to_string(getpid()) + "_" + name + ".jsonl")).string();
  std::ofstream(path) << text;
  return path;
}

TEST(JsonLinesTest, VisitsEveryObjectLineWithItsLineNumberAndSkipsBlankLines) {
  const std::string path = Write("ok", "{\"a\": 1}\n\n   \n{\"a\": 2}\n");
  std::vector<int> values;
  std::vector<std::string> wheres;
  ASSERT_TRUE(ForEachJsonLine(path, [&](const nlohmann::json& j, const std::string& where) {
                values.push_back(j["a"]);
                wheres.push_back(where);
                return absl::OkStatus();
              }).ok());
  EXPECT_EQ(values, (std::vector<int>{1, 2}));
  EXPECT_EQ(wheres, (std::vector<std::string>{path + ":1", path + ":4"}));
  std::filesystem::remove(path);
}

TEST(JsonLinesTest, MissingFileIsNotFound) {
  const absl::Status s = ForEachJsonLine("/nonexistent/x.jsonl", [](const nlohmann::json&, const std::string&) {
    return absl::OkStatus();
  });
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(s.message()), HasSubstr("/nonexistent/x.jsonl: cannot be opened"));
}

TEST(JsonLinesTest, ALineThatIsNotAnObjectNamesItsLine) {
  for (const std::string bad : {"[1, 2]", "{\"a\": ", "42"}) {
    const std::string path = Write("bad", "{\"a\": 1}\n" + bad + "\n");
    int visited = 0;
    const absl::Status s = ForEachJsonLine(path, [&](const nlohmann::json&, const std::string&) {
      ++visited;
      return absl::OkStatus();
    });
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(std::string(s.message()), HasSubstr(path + ":2: not a JSON object")) << bad;
    EXPECT_EQ(visited, 1);
    std::filesystem::remove(path);
  }
}

TEST(JsonLinesTest, TheVisitorsErrorStopsTheRead) {
  const std::string path = Write("stop", "{\"a\": 1}\n{\"a\": 2}\n{\"a\": 3}\n");
  int visited = 0;
  const absl::Status s = ForEachJsonLine(path, [&](const nlohmann::json& j, const std::string& where) {
    ++visited;
    return j["a"] == 2 ? absl::FailedPreconditionError(where + ": two") : absl::OkStatus();
  });
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(std::string(s.message()), path + ":2: two");
  EXPECT_EQ(visited, 2);
  std::filesystem::remove(path);
}

}  // namespace
}  // namespace flare
