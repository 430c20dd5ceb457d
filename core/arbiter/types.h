// Value types of the arbiter: what an episode or a monitor window looks like to a backend, and what
// a backend answers. Plain C++ (no gRPC, no curl), so the orchestrator and the CLI can use them directly.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/time/time.h"
#include "core/sim/types.h"

namespace flare::arbiter {

enum class RecoveryStrategy { kUnspecified, kRetry, kReset, kUndecided };
// "unspecified", "retry", "reset", "undecided".
const char* RecoveryStrategyName(RecoveryStrategy strategy);

// An object-centric reset skill as the arbiter sees it (mirrors sim::ResetSkill).
struct ResetSkillInfo {
  std::string object;
  std::string instruction;
  std::vector<std::string> ood_predicates;
};

// The task, for prompts and for the oracle.
struct TaskContext {
  std::string task_id;
  std::string instruction;
  std::vector<ResetSkillInfo> reset_skills;  // empty means "take them from the task config"
};

// Ground truth at one frame (from flare-sim's PrivilegedState or an Env): what the oracle reads.
struct PrivilegedSnapshot {
  std::map<std::string, bool> ood_predicates;
  std::map<std::string, int> subtask_signals;
  std::vector<std::string> grasped_objects;
  // The objects out of the hand still moving (sim::Env::LooseMovingObjects): the oracle reads a
  // frame in which one moves and no skill is called for as unsettled (OracleTask::Analyze).
  std::vector<std::string> moving_objects;
  bool success = false;
  std::optional<Pose> eef_pose_W;  // the grip site, when the frame carries it
};

// One camera image: raw RGB, or already JPEG-encoded bytes (then `rgb` is empty).
struct FrameImage {
  std::string name;  // robomimic key, e.g. "agentview_image"
  sim::Image rgb;
  std::string jpeg;
};

struct Frame {
  int step = 0;
  double time_s = 0;
  std::vector<FrameImage> images;
  std::optional<PrivilegedSnapshot> privileged;  // required by the oracle, ignored by the others
};

// One episode to analyse offline.
struct Episode {
  std::string episode_id;  // for audits and the replay backend; never a metric label
  TaskContext task;
  std::vector<Frame> frames;  // in step order
  int num_steps = 0;          // control steps in the episode; 0 means last frame's step + 1
  std::string video_mp4;      // optional: the whole episode as an mp4 (the gemini backend can send it)
};

struct FailureAnalysis {
  std::string failure_reason;
  RecoveryStrategy recovery_strategy = RecoveryStrategy::kUnspecified;
  std::string reset_object;              // with kReset only
  std::vector<std::string> error_group;  // with kReset: the objects whose relative poses form the error
  int failure_timestep = -1;             // control step; -1 when unknown
  std::string failure_description;
  double confidence = 0;
  // Audit fields.
  std::string backend;         // "oracle" for the privileged-state oracle, else the model backend's name
  bool from_privileged_state = false;  // true only for the oracle: never report it as an MLLM result
  double latency_ms = 0;
  std::string raw_response;    // the model's last reply (empty for the oracle)
  std::string undecided_reason;  // with kUndecided: why no answer was accepted
  int model_calls = 0;         // replies requested (re-asks and self-consistency samples included)
  int http_retries = 0;        // HTTP attempts beyond the first, summed over calls
  int parse_failures = 0;      // replies rejected by extraction or validation
};

// One choice of the online monitor. Letter "A" always means "the scene is valid" (continue the task,
// or: the reset is done); the others name a reset skill.
struct MonitorOption {
  std::string letter;
  std::string description;
  std::string reset_skill;  // empty for "A"
};

// What the monitor judges: the task, the options, the latest frames, and whether a reset skill runs.
struct MonitorWindow {
  TaskContext task;
  std::vector<MonitorOption> options;  // empty means "build them from the task's reset skills"
  std::vector<Frame> frames;           // oldest first; the last one is the current scene
  std::string active_reset_skill;      // empty while the task policy runs
};

struct Verdict {
  int step = 0;  // the latest frame the verdict saw
  std::string option;       // the letter chosen; empty when undecided
  std::string reset_skill;  // the chosen option's reset skill; empty when the scene is valid
  bool scene_valid = false;
  bool undecided = false;   // no acceptable answer: the caller keeps its current mode
  bool unrecoverable = false;  // oracle only: the scene is broken in a way no reset skill covers
  double confidence = 0;
  std::string rationale;
  std::string backend;
  bool from_privileged_state = false;
  double latency_ms = 0;
  std::string raw_response;
  int model_calls = 0;
  int http_retries = 0;
  int parse_failures = 0;
};

// Per call: the caller's deadline and sampling.
struct CallOptions {
  absl::Time deadline = absl::InfiniteFuture();
  int samples = 1;            // > 1: self-consistency, majority vote over this many replies
  double temperature = 0.0;   // used when samples == 1; samples > 1 use sample_temperature
  double sample_temperature = 0.7;
};

}  // namespace flare::arbiter
