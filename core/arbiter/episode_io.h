// Files the arbiter evaluation reads and writes: recorded episodes (frames as JPEG files plus the
// privileged snapshot of every step) and labels. All JSON; files are written to a temporary name
// and renamed, and every reader names the file, line and field it rejects.
//
// Episode file: {"episode_id", "task_id", "num_steps", "frames": [{"step", "time_s",
//   "images": {"agentview_image": "<jpeg path relative to the episode file>"},
//   "privileged": {"ood_predicates": {...}, "subtask_signals": {...}, "moving_objects": [...],
//   "success": bool}}]} ("moving_objects", the loose objects still moving, may be absent: none)
// Labels file (JSON lines): {"episode_id", "task_id", "episode": "<episode file, relative to the
//   labels file>", "label": {"recovery_strategy": "retry" | "reset" | "unrecoverable",
//   "reset_object": string | null, "failure_timestep": int}, "fault": {...free-form provenance...}}
// "unrecoverable" is the paper's scope-out (an object out of reach, say): no skill is right, and a
// backend is right to stay undecided; such episodes are scored apart from retry/reset.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/common/file_io.h"
#include "core/arbiter/types.h"

namespace flare::arbiter {

struct Label {
  std::string episode_id;
  std::string task_id;
  std::string episode_path;  // resolved (absolute or relative to the working directory)
  RecoveryStrategy recovery_strategy = RecoveryStrategy::kUnspecified;  // unset when unrecoverable
  bool unrecoverable = false;
  std::string reset_object;
  int failure_timestep = -1;
};

// Writes `episode` to `path`, its JPEG images (FrameImage::jpeg, or encoded from rgb at `quality`)
// beside it as <stem>_<step>_<camera>.jpg.
absl::Status WriteEpisodeFile(const Episode& episode, const std::string& path, int quality = 85);
// Reads an episode file with its images (as JPEG bytes).
absl::StatusOr<Episode> ReadEpisodeFile(const std::string& path);

absl::StatusOr<std::vector<Label>> ReadLabels(const std::string& path);
using ::flare::WriteFileAtomically;  // core/common/file_io.h

}  // namespace flare::arbiter
