// The arbiter's front door for the service, the CLI and in-process callers: an Analyst answers
// offline analyses and online monitor windows for any task of the catalog.
//
//   OracleAnalyst: privileged state (see oracle.h); labelled "oracle", from_privileged_state = true.
//   ModelAnalyst: a ModelClient (openai, gemini, replay) with the task's prompt templates, keyframe
//     sampling and JPEG encoding, reply extraction and validation, one re-ask carrying the validation
//     error, then a typed undecided result; optional self-consistency voting.
//
// Transport failures (UNAVAILABLE, DEADLINE_EXCEEDED, RESOURCE_EXHAUSTED, ...) are returned as
// statuses so the caller can retry; a reply that never validates is an OK result with
// recovery_strategy kUndecided (or Verdict::undecided), never an invented answer.
#pragma once

#include <map>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "core/arbiter/media.h"
#include "core/arbiter/model_client.h"
#include "core/arbiter/parse.h"
#include "core/arbiter/oracle.h"
#include "core/arbiter/prompts.h"
#include "core/arbiter/types.h"
#include "core/sim/task_spec.h"

namespace flare::arbiter {

// Every task's spec, prompt config and oracle, loaded and validated once.
class TaskCatalog {
 public:
  struct Entry {
    sim::TaskSpec spec;
    PromptConfig prompts;
    OracleTask oracle;
  };
  // Loads every task of `task_dir` (empty: sim::DefaultTaskConfigDir()) and its prompt config from
  // `prompt_dir` (empty: DefaultPromptDir()); the first broken file stops it, named.
  static absl::StatusOr<std::shared_ptr<const TaskCatalog>> Load(const std::string& task_dir = "",
                                                                 const std::string& prompt_dir = "");
  // NOT_FOUND naming the known tasks.
  absl::StatusOr<const Entry*> Find(const std::string& task_id) const;
  std::vector<std::string> task_ids() const;

 private:
  std::map<std::string, Entry> entries_;
};

class Analyst {
 public:
  virtual ~Analyst() = default;
  virtual std::string backend() const = 0;
  virtual bool from_privileged_state() const = 0;
  virtual absl::StatusOr<FailureAnalysis> Analyze(const Episode& episode, const CallOptions& options) = 0;
  virtual absl::StatusOr<Verdict> Judge(const MonitorWindow& window, const CallOptions& options) = 0;
};

std::unique_ptr<Analyst> CreateOracleAnalyst(std::shared_ptr<const TaskCatalog> catalog);

struct ModelAnalystOptions {
  KeyframeOptions analysis_frames;               // offline: sampling over the whole episode
  KeyframeOptions monitor_frames{4, 0.0, 85, {"agentview_image"}};  // online: the latest frames
  bool send_video_when_available = true;         // gemini: send Episode::video_mp4 instead of frames
  int max_output_tokens = 1024;
};

std::unique_ptr<Analyst> CreateModelAnalyst(std::shared_ptr<const TaskCatalog> catalog,
                                            std::unique_ptr<ModelClient> client, ModelAnalystOptions options = {});

// The validation constraints of an episode of `entry`'s task.
AnalysisConstraints ConstraintsFor(const TaskCatalog::Entry& entry, const TaskContext& task, int num_steps);

}  // namespace flare::arbiter
