// A task definition, loaded from a JSON file under configs/tasks/ and validated at load time.
// Geometry belongs to the task's kind (see model_builder.h); everything that varies between
// variants (ranges, instruction, subtasks, reset skills) lives in the file.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace flare::sim {

enum class TaskKind { kStack, kStackThree, kCoffee, kThreading, kThreePieceAssembly };
const char* TaskKindName(TaskKind kind);

// Uniform placement of one object relative to the table centre (0, 0, table top).
struct PlacementRange {
  std::string object;
  double x_min_m = 0, x_max_m = 0;
  double y_min_m = 0, y_max_m = 0;
  double yaw_min_rad = 0, yaw_max_rad = 0;
};

// One MimicGen subtask: the object its segment is relative to and the signal that ends it
// (empty for the last subtask, which ends with the episode).
struct Subtask {
  std::string object;
  std::string term_signal;
};

// An object-centric reset skill (FLARE's "Reset"): the object it restores and its instruction.
struct ResetSkill {
  std::string object;
  std::string instruction;
  std::vector<std::string> ood_predicates;  // predicates of OodPredicates() that call for this skill
};

struct TaskSpec {
  std::string id;
  TaskKind kind = TaskKind::kStack;
  std::string instruction;
  int horizon_steps = 500;
  std::vector<PlacementRange> placement;  // in placement order
  std::vector<Subtask> subtasks;
  int subtask_offset_min = 5, subtask_offset_max = 10;
  std::string source_selection = "random";  // "nearest" or "random"
  int nearest_k = 3;
  std::vector<ResetSkill> reset_skills;
  double agentview_distance_scale = 1.0;  // D1 variants of Stack use a wider front view
  std::string source_path;                // the file it came from, for messages
};

// Parses and validates one task file's JSON text; `source` names it in error messages.
absl::StatusOr<TaskSpec> ParseTaskSpec(const std::string& json_text, const std::string& source);
// Loads configs/tasks/<id>.json from `config_dir`.
absl::StatusOr<TaskSpec> LoadTaskSpec(const std::string& config_dir, const std::string& task_id);
// Every task id found in `config_dir`, sorted.
absl::StatusOr<std::vector<std::string>> ListTaskIds(const std::string& config_dir);
// The task config directory: $FLARE_CONFIG_DIR, else the source tree's configs/tasks.
std::string DefaultTaskConfigDir();

}  // namespace flare::sim
