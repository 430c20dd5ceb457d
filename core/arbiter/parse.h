// Reading model replies: the JSON object inside a reply, its validation against the task, and the
// multiple-choice answer of the online monitor. Every rejection says what is wrong, so the message
// can be sent back to the model once ("re-ask") and logged.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/types.h"

namespace flare::arbiter {

// The first balanced JSON object of `reply`, as text. A fenced block (a line starting with ```,
// optionally ```json, up to a line starting with ```) is searched first; otherwise the whole reply,
// so prose before or after the object is skipped. Braces inside JSON strings (with escapes) do not
// count. INVALID_ARGUMENT when there is no object, or when the reply ends inside one (truncated).
absl::StatusOr<std::string> ExtractJsonObject(std::string_view reply);

// What a valid analysis must satisfy for this task and episode.
struct AnalysisConstraints {
  std::vector<std::string> resettable_objects;  // reset_object must be one of them
  // Objects an error group may name (scene objects and resettable ones); empty skips the check.
  std::vector<std::string> known_objects;
  int num_steps = 0;  // failure_timestep must lie in [0, num_steps); 0 skips the check
};

// Parses and validates the analysis JSON (fields: failure_reason, recovery_strategy "retry" |
// "reset", reset_object (null with retry), error_group, failure_timestep, failure_description,
// confidence). The strategy and object names are matched without regard to case and surrounding
// space and returned in their canonical spelling. INVALID_ARGUMENT naming the first broken rule.
absl::StatusOr<FailureAnalysis> ParseFailureAnalysis(std::string_view json_text, const AnalysisConstraints& c);
// ExtractJsonObject, then ParseFailureAnalysis.
absl::StatusOr<FailureAnalysis> ParseAnalysisReply(std::string_view reply, const AnalysisConstraints& c);

// The letter chosen in a monitor reply. Looks for the last "answer" phrase ("The answer is B",
// "answer: **(b)**", "Answer - [C].") and takes the single letter after it, ignoring markdown
// bold/italics, brackets, quotes and case; a reply that is only a letter ("B", "**C**") also counts.
// INVALID_ARGUMENT when no letter is found or it is not one of `letters`.
absl::StatusOr<std::string> ParseChoice(std::string_view reply, const std::vector<std::string>& letters);

}  // namespace flare::arbiter
