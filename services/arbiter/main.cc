// flare-arbiter: serves ArbiterService (proto/flare/v1/arbiter.proto), the standard gRPC health
// service and server reflection, and Prometheus metrics at http://<host>:<metrics_port>/metrics.
// Optionally over TLS and with a bearer token (services/common/server_flags.h).
// API keys are read from the environment variables named by --openai_api_key_env and
// --gemini_api_key_env; they are never logged. SIGTERM or SIGINT shuts it down gracefully.
#include <iostream>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "core/arbiter/backends.h"
#include "services/arbiter/arbiter_service.h"
#include "services/common/metrics.h"
#include "services/common/server_flags.h"

// Offline analysis requests carry whole episodes of frames.
FLARE_SERVER_FLAGS(/*port=*/50053, /*metrics_port=*/9103, /*max_message_bytes=*/int64_t{64} << 20);
ABSL_FLAG(std::string, config_dir, "", "Task config directory; empty: $FLARE_CONFIG_DIR, else configs/tasks.");
ABSL_FLAG(std::string, prompt_dir, "", "Prompt config directory; empty: $FLARE_PROMPT_DIR, else configs/prompts.");
ABSL_FLAG(std::string, backends, "oracle", "Comma-separated backends to serve: oracle, openai, gemini, replay.");
ABSL_FLAG(std::string, default_backend, "oracle", "Backend for requests that name none.");
ABSL_FLAG(std::string, openai_base_url, "https://api.openai.com/v1", "OpenAI-compatible API base URL (vLLM, llama.cpp, Ollama /v1, ...).");
ABSL_FLAG(std::string, openai_model, "gpt-4o", "Model name sent to the OpenAI-compatible API.");
ABSL_FLAG(std::string, openai_api_key_env, "OPENAI_API_KEY", "Environment variable holding the OpenAI-compatible API key.");
ABSL_FLAG(bool, openai_json_schema, true, "Send response_format json_schema (turn off for servers without it).");
ABSL_FLAG(std::string, gemini_base_url, "https://generativelanguage.googleapis.com/v1beta", "Gemini API base URL.");
ABSL_FLAG(std::string, gemini_model, "gemini-2.5-pro", "Gemini model name.");
ABSL_FLAG(std::string, gemini_api_key_env, "GEMINI_API_KEY", "Environment variable holding the Gemini API key.");
ABSL_FLAG(std::string, replay_file, "", "JSON-lines file of recorded replies for the replay backend.");
ABSL_FLAG(double, http_connect_timeout_s, 5.0, "HTTP connect timeout per attempt.");
ABSL_FLAG(double, http_attempt_timeout_s, 120.0, "HTTP timeout per attempt, connect to last byte.");
ABSL_FLAG(int, http_max_attempts, 4, "HTTP attempts in all on 429/5xx/refused connections.");
ABSL_FLAG(int, analysis_max_frames, 16, "Most keyframes sent per offline analysis.");
ABSL_FLAG(double, analysis_fps, 2.0, "Keyframes per second of simulated time for offline analysis (0: all).");
ABSL_FLAG(int, monitor_max_frames, 4, "Most frames sent per monitor verdict.");
ABSL_FLAG(int, jpeg_quality, 85, "JPEG quality of the frames sent (1-100).");
ABSL_FLAG(std::string, cameras, "agentview_image", "Comma-separated camera images sent per frame.");
ABSL_FLAG(double, monitor_period_s, 0.5, "Default monitor period in simulated seconds.");

namespace {

int Fail(const std::string& message) {
  std::cerr << "flare-arbiter: " << message << "\n";
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("flare-arbiter: failure analysis and online monitoring with pluggable backends.");
  absl::ParseCommandLine(argc, argv);
  absl::StatusOr<flare::services::ServerOptions> server_options = flare::services::ServerOptionsFromFlags("flare-arbiter");
  if (!server_options.ok()) return Fail(server_options.status().ToString());
  absl::StatusOr<flare::services::ShutdownSignals> signals = flare::services::ShutdownSignals::Block();
  if (!signals.ok()) return Fail(signals.status().ToString());

  auto catalog = flare::arbiter::TaskCatalog::Load(absl::GetFlag(FLAGS_config_dir), absl::GetFlag(FLAGS_prompt_dir));
  if (!catalog.ok()) return Fail(catalog.status().ToString());

  flare::arbiter::BackendSettings settings;
  flare::arbiter::HttpClientOptions http;
  http.connect_timeout_s = absl::GetFlag(FLAGS_http_connect_timeout_s);
  http.attempt_timeout_s = absl::GetFlag(FLAGS_http_attempt_timeout_s);
  http.retry.max_attempts = absl::GetFlag(FLAGS_http_max_attempts);
  settings.openai.base_url = absl::GetFlag(FLAGS_openai_base_url);
  settings.openai.model = absl::GetFlag(FLAGS_openai_model);
  settings.openai.api_key_env = absl::GetFlag(FLAGS_openai_api_key_env);
  settings.openai.json_schema = absl::GetFlag(FLAGS_openai_json_schema);
  settings.openai.http = http;
  settings.gemini.base_url = absl::GetFlag(FLAGS_gemini_base_url);
  settings.gemini.model = absl::GetFlag(FLAGS_gemini_model);
  settings.gemini.api_key_env = absl::GetFlag(FLAGS_gemini_api_key_env);
  settings.gemini.http = http;
  settings.replay_file = absl::GetFlag(FLAGS_replay_file);
  const std::vector<std::string> cameras = absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',', absl::SkipEmpty());
  settings.analyst.analysis_frames = {absl::GetFlag(FLAGS_analysis_max_frames), absl::GetFlag(FLAGS_analysis_fps),
                                      absl::GetFlag(FLAGS_jpeg_quality), cameras};
  settings.analyst.monitor_frames = {absl::GetFlag(FLAGS_monitor_max_frames), 0.0, absl::GetFlag(FLAGS_jpeg_quality), cameras};
  for (const auto* frames : {&settings.analyst.analysis_frames, &settings.analyst.monitor_frames}) {
    if (auto st = flare::arbiter::ValidateKeyframeOptions(*frames); !st.ok()) return Fail(st.ToString());
  }

  std::map<std::string, std::unique_ptr<flare::arbiter::Analyst>> analysts;
  const std::vector<std::string> backend_names = absl::StrSplit(absl::GetFlag(FLAGS_backends), ',', absl::SkipEmpty());
  for (const std::string& name : backend_names) {
    auto analyst = flare::arbiter::CreateAnalyst(name, settings, *catalog);
    if (!analyst.ok()) return Fail(absl::StrCat("--backends: ", analyst.status().ToString()));
    analysts[name] = *std::move(analyst);
  }

  flare::metrics::Registry registry;
  flare::services::ArbiterServiceOptions options;
  options.default_backend = absl::GetFlag(FLAGS_default_backend);
  options.default_period_s = absl::GetFlag(FLAGS_monitor_period_s);
  auto service = flare::services::ArbiterServiceImpl::Create(options, *catalog, std::move(analysts), registry);
  if (!service.ok()) return Fail(service.status().ToString());

  auto server = flare::services::GrpcServer::Start(*server_options, {service->get()}, &registry);
  if (!server.ok()) return Fail(server.status().ToString());
  std::cerr << "flare-arbiter: " << (*server)->Describe() << "; backends " << absl::GetFlag(FLAGS_backends)
            << ", default " << options.default_backend << "\n";

  std::cerr << "flare-arbiter: " << signals->Wait() << ", shutting down\n";
  (*server)->Shutdown();
  std::cerr << "flare-arbiter: stopped\n";
  return 0;
}
