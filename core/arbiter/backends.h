// One place that builds an Analyst by backend name from plain settings, shared by flare-arbiter's
// flags and `flare arbiter-eval`.
#pragma once

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "core/arbiter/arbiter.h"

namespace flare::arbiter {

struct BackendSettings {
  OpenAiOptions openai;
  GeminiOptions gemini;
  std::string replay_file;
  ModelAnalystOptions analyst;
};

// "oracle", "openai", "gemini" or "replay"; NOT_FOUND for another name, the client's own
// INVALID_ARGUMENT for bad settings (e.g. a replay file that does not parse).
absl::StatusOr<std::unique_ptr<Analyst>> CreateAnalyst(const std::string& backend, const BackendSettings& settings,
                                                       std::shared_ptr<const TaskCatalog> catalog);
const std::vector<std::string>& BackendNames();

}  // namespace flare::arbiter
