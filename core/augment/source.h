// MimicGen source datasets for augmentation: loaded, validated against a task and segmented by
// the subtask termination signals of datagen_info.
//
// A source is any robomimic/MimicGen HDF5 file whose demos carry datagen_info (target_pose,
// gripper_action, object_poses/<obj>, subtask_term_signals/<signal>): the files `flare demos`
// writes, and MimicGen's own prepared source datasets.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/common/pose.h"
#include "core/data/episode.h"
#include "core/sim/task_spec.h"

namespace flare::augment {

// One source demo reduced to what generation needs.
struct SourceDemo {
  std::string name;  // demo_<i> in the source file
  int index = 0;     // its position among the source's demos (recorded as src_demo_inds)
  std::vector<Pose> target_pose_W;  // the controller targets the source commanded, per step
  std::vector<double> gripper_action;
  std::vector<Pose> eef_pose_W;  // measured grip-site poses (target poses when the source lacks them)
  // Pose of each subtask's reference object, per step (indexed like TaskSpec::subtasks).
  std::vector<std::vector<Pose>> subtask_object_pose_W;
  // For every subtask but the last: the first step at which its termination signal goes 0 -> 1.
  // Boundaries are strictly increasing and inside (0, N).
  std::vector<int> boundaries;
  int num_steps() const { return static_cast<int>(target_pose_W.size()); }
};

struct SourceSet {
  sim::TaskSpec spec;
  std::vector<SourceDemo> demos;
  std::string path;             // the file, for messages
  std::string env_name;         // the source's env_args.env_name
  std::string env_kwargs_json;  // the source's env_args.env_kwargs
};

// MimicGen/robomimic environment names to FLARE task ids: "StackThree_D1" -> "stack_three_d1".
std::string TaskIdFromEnvName(const std::string& env_name);
// And back: "stack_three_d1" -> "StackThree_D1".
std::string EnvNameFromTaskId(const std::string& task_id);

// First t with signal[t - 1] == 0 and signal[t] == 1 (t >= 1), or -1 when the signal never rises.
int FirstRisingEdge(const std::vector<int>& signal);

// Validates one demo against the task and extracts its segmentation. `where` names it in
// messages. INVALID_ARGUMENT when datagen_info is missing, a subtask's object has no poses,
// a termination signal is absent or never rises, or boundaries are out of order.
absl::StatusOr<SourceDemo> MakeSourceDemo(const sim::TaskSpec& spec, const data::EpisodeRecord& record,
                                          const std::string& name, int index, const std::string& where);

// Opens `path` with DatasetReader and builds the source set for a task. The task is `task_id`
// when non-empty, else the source's data/task_id attribute, else the task named by its
// env_args.env_name. Errors: those of DatasetReader::Open (NOT_FOUND, INVALID_ARGUMENT, DATA_LOSS);
// INVALID_ARGUMENT for a source with no demos, a source whose task differs from `task_id`
// (task mismatch), or a demo that MakeSourceDemo rejects; NOT_FOUND for an unknown task.
absl::StatusOr<SourceSet> LoadSource(const std::string& path, const std::string& task_id,
                                     const std::string& config_dir);

}  // namespace flare::augment
