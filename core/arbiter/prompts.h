// Prompt templates and per-task arbiter facts, loaded from configs/prompts/<task>.json (or, when no
// file names the task itself, <task kind>.json) and validated at load time.
//
// The offline analysis prompt is assembled from sections in this order: background, the objects and
// which of them can be reset, the error-group concept, the blocking rule (reset first the object that
// has to be moved first), the analysis tasks, the JSON output. The online monitor prompt: background,
// the task's correct step sequence, one lettered option per choice, and a fixed answer sentence.
// Templates may use {{variable}}; an unknown variable fails at load time, naming file and field.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/types.h"
#include "core/sim/task_spec.h"

namespace flare::arbiter {

// What an OOD predicate means, for the oracle and for option texts.
struct PredicateFacts {
  std::string reason;                    // short failure_reason, e.g. "pod toppled"
  std::vector<std::string> error_group;  // objects whose relative poses make up the error
  // "recovery": "retry" — a break the task's own policy recovers from more often than any reset
  // skill does: the oracle lets the task go on (no skill may list it). Default "reset": a skill
  // that lists the predicate is called, and a predicate no skill lists is out of scope.
  bool task_recovers = false;
};

struct PromptConfig {
  std::string source_path;
  std::vector<std::string> task_ids;  // tasks this file serves (matched by id, else by kind)
  std::string task_kind;
  std::map<std::string, std::string> object_descriptions;  // scene and resettable objects
  std::vector<std::string> reset_order;  // resettable objects, the one to handle first first
  std::map<std::string, PredicateFacts> predicates;
  // Analysis sections.
  std::string background, objects_section, error_group_section, blocking_rule, output_section;
  std::vector<std::string> analysis_tasks;
  // Monitor sections.
  std::string monitor_background;
  std::vector<std::string> monitor_steps;
  std::string valid_option;        // option A while the task runs
  std::string reset_done_option;   // option A while a reset skill runs
  std::map<std::string, std::string> reset_options;  // reset skill object -> option text
  std::string answer_sentence;     // must contain {{letters}}

  std::vector<std::string> KnownObjects() const;
};

// Variables a template may use.
const std::vector<std::string>& PromptVariables();

// Parses and validates one file's text; `source` names it in messages.
absl::StatusOr<PromptConfig> ParsePromptConfig(const std::string& json_text, const std::string& source);
// Loads <dir>/<task id>.json, else <dir>/<kind>.json, and checks it covers the spec's reset skills.
absl::StatusOr<PromptConfig> LoadPromptConfig(const std::string& dir, const sim::TaskSpec& spec);
// $FLARE_PROMPT_DIR, else the source tree's configs/prompts.
std::string DefaultPromptDir();

// The task context of a spec (instruction and reset skills).
TaskContext ContextFromSpec(const sim::TaskSpec& spec);

// Replaces every {{name}} from `vars`; INVALID_ARGUMENT naming an unknown or unclosed variable.
absl::StatusOr<std::string> RenderTemplate(const std::string& text, const std::map<std::string, std::string>& vars);

struct AnalysisPromptInputs {
  int num_frames = 0;
  std::vector<int> frame_steps;  // control step of each frame sent, in order
  int num_steps = 0;
  double fps = 0;  // frames per second of simulated time in what is sent (0 when unknown)
};
absl::StatusOr<std::string> RenderAnalysisPrompt(const PromptConfig& config, const TaskContext& task,
                                                 const AnalysisPromptInputs& inputs);

// Options of the monitor: A = the scene is valid (continue / reset done), then one per reset skill in
// reset_order.
std::vector<MonitorOption> MonitorOptions(const PromptConfig& config, const TaskContext& task,
                                          const std::string& active_reset_skill);
absl::StatusOr<std::string> RenderMonitorPrompt(const PromptConfig& config, const MonitorWindow& window,
                                                const std::vector<MonitorOption>& options);

// The JSON schema of the analysis reply (for response_format / responseSchema), with the task's
// resettable objects as the reset_object enum.
std::string AnalysisJsonSchema(const TaskContext& task, bool gemini_dialect);

}  // namespace flare::arbiter
