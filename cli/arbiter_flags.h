// The arbiter backend's command-line options, shared by the subcommands that build an Analyst
// (`flare arbiter-eval`, `flare mine`).
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "cli/cli.h"
#include "core/arbiter/backends.h"

namespace flare::cli {

// Options with a value: replay, openai_base_url, openai_model, openai_api_key_env, gemini_base_url,
// gemini_model, gemini_api_key_env, max_frames, fps. The flag no_json_schema is the caller's to list.
const std::vector<std::string>& ArbiterBackendOptions();
// INVALID_ARGUMENT for a malformed number.
absl::StatusOr<arbiter::BackendSettings> ArbiterBackendSettings(const Args& args);

}  // namespace flare::cli
