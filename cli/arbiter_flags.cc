#include "cli/arbiter_flags.h"

namespace flare::cli {

const std::vector<std::string>& ArbiterBackendOptions() {
  static const std::vector<std::string> kOptions = {
      "replay",          "openai_base_url", "openai_model",       "openai_api_key_env", "gemini_base_url",
      "gemini_model",    "gemini_api_key_env", "max_frames",      "fps"};
  return kOptions;
}

absl::StatusOr<arbiter::BackendSettings> ArbiterBackendSettings(const Args& args) {
  arbiter::BackendSettings settings;
  settings.replay_file = args.Get("replay");
  if (args.Has("openai_base_url")) settings.openai.base_url = args.Get("openai_base_url");
  if (args.Has("openai_model")) settings.openai.model = args.Get("openai_model");
  if (args.Has("openai_api_key_env")) settings.openai.api_key_env = args.Get("openai_api_key_env");
  settings.openai.json_schema = !args.Has("no_json_schema");
  if (args.Has("gemini_base_url")) settings.gemini.base_url = args.Get("gemini_base_url");
  if (args.Has("gemini_model")) settings.gemini.model = args.Get("gemini_model");
  if (args.Has("gemini_api_key_env")) settings.gemini.api_key_env = args.Get("gemini_api_key_env");
  auto max_frames = args.GetInt("max_frames", settings.analyst.analysis_frames.max_frames);
  if (!max_frames.ok()) return max_frames.status();
  auto fps = args.GetDouble("fps", settings.analyst.analysis_frames.fps);
  if (!fps.ok()) return fps.status();
  settings.analyst.analysis_frames.max_frames = *max_frames;
  settings.analyst.analysis_frames.fps = *fps;
  return settings;
}

}  // namespace flare::cli
