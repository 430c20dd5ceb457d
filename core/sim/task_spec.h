// A task definition, loaded from a JSON file under configs/tasks/ and validated at load time.
// Geometry belongs to the task's kind (see model_builder.h); everything that varies between
// variants (ranges, instruction, subtasks, reset skills) lives in the file.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/sim/failure_asset.h"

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
  // The object's symmetry about its own z axis (radians; 0: none). Augmentation re-targets the
  // segment to the symmetric copy of the object's frame nearest the source's, so an object that
  // looks the same turned by this angle (the pod's 12-sided prism: pi/6) does not swing the whole
  // approach around it.
  double yaw_symmetry_rad = 0;
};

// An object-centric reset skill (FLARE's "Reset"): the object it restores and its instruction.
struct ResetSkill {
  std::string object;
  std::string instruction;
  std::vector<std::string> ood_predicates;  // predicates of OodPredicates() that call for this skill
  // Bodies whose relative poses make up the failure (the first is the anchor of its failure
  // asset). Default: {object}. The coffee lid's group is the machine (which carries the lid's
  // hinge) and the pod under the lid.
  std::vector<std::string> error_group;
  // MimicGen subtasks of the skill's demonstrations. Default: grasp the anchor, then a segment
  // relative to the anchor.
  std::vector<Subtask> subtasks;
  int horizon_steps = 300;  // control steps of one reset episode
  // The share of the skill's reset scenes that start with the hand where the failure left it
  // (when the asset records it; the rest start from the home pose). In the closed loop the skill
  // takes over from that hand, not from home. Off by default: the pod and tripod experts fail
  // from such hands; coffee_d0's lid sets 0.5 (docs/reset.md).
  double hand_start_prob = 0.0;
  // When > 0, the skill is only done once the hand is back home as well: the grip site within
  // this distance (metres) of its home position and turned at most 20 degrees from its home
  // orientation (sim::HandAtHome). So the reset demos (which end when
  // the skill's success fires) show the withdrawal, and the oracle hands back to the task only
  // then. A task adapter handed a hand still low beside the object, or anywhere but home, mostly
  // fails from there (docs/reset.md). 0: the object's condition alone.
  double hand_home_tol_m = 0.0;
  // Where stage 4 puts the error group: "random" (anywhere valid on the table, any yaw) or
  // "task_range" (the anchor within the task's own placement range for it: for a group anchored
  // by an object the robot does not move, such as the coffee machine, or an object that should
  // come back where the task puts it, such as the coffee pod).
  std::string group_placement = "random";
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
  // The stack experts hold the placed cube still, closed, for their pause before letting go
  // (off: they let go while still pressing down, so no demo shows a hand held still on the target
  // before a release; docs/policy.md, the held-still count).
  bool expert_settle_before_release = false;
  std::string source_path;                // the file it came from, for messages
  // Set on a reset skill's own environment (MakeResetTaskSpec): Env::Reset then builds failure
  // scenes from `failure_assets` (stage 4) and Env::Success is the skill's success condition.
  std::string reset_skill;
  std::vector<FailureAsset> failure_assets;
};

// Parses and validates one task file's JSON text; `source` names it in error messages.
absl::StatusOr<TaskSpec> ParseTaskSpec(const std::string& json_text, const std::string& source);
// Loads configs/tasks/<id>.json from `config_dir`.
absl::StatusOr<TaskSpec> LoadTaskSpec(const std::string& config_dir, const std::string& task_id);
// Every task id found in `config_dir`, sorted.
absl::StatusOr<std::vector<std::string>> ListTaskIds(const std::string& config_dir);
// The reset skill named `skill` (its object), or null.
const ResetSkill* FindResetSkill(const TaskSpec& spec, const std::string& skill);
// The environment of one reset skill of `task`: id, instruction, subtasks, horizon and success
// condition become the skill's; Reset() places the given assets. NOT_FOUND for a skill the task
// lacks (the message lists its skills); INVALID_ARGUMENT for an asset of another task or skill.
// Assets may be empty here (Env::Reset then fails with FAILED_PRECONDITION).
absl::StatusOr<TaskSpec> MakeResetTaskSpec(const TaskSpec& task, const std::string& skill,
                                           std::vector<FailureAsset> assets);
// Reset datasets carry their skill and assets in env_args.env_kwargs
// ({"reset_skill": S, "failure_assets": [asset, ...], ...}); ApplyEnvKwargs turns a task into that
// skill's environment, and returns it unchanged when env_kwargs name no reset skill.
// INVALID_ARGUMENT (naming `where`) for malformed env_kwargs or assets.
absl::StatusOr<TaskSpec> ApplyEnvKwargs(const TaskSpec& task, const std::string& env_kwargs_json,
                                        const std::string& where);
// env_kwargs JSON text for a spec (with its reset skill and assets when it has one).
std::string EnvKwargsJson(const TaskSpec& spec);

// The task config directory: $FLARE_CONFIG_DIR, else the source tree's configs/tasks.
std::string DefaultTaskConfigDir();

}  // namespace flare::sim
