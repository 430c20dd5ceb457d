// Clients of multimodal model APIs, behind one interface: a request of turns (text and images, or an
// mp4) in, the model's reply text out. Parsing and validation live above (arbiter.h), so every
// backend gets the same extraction, re-ask and undecided handling.
//
//   openai: POST <base_url>/chat/completions (OpenAI's wire format, which vLLM, llama.cpp's server,
//           Ollama's /v1 and Gemini's OpenAI-compatible endpoint speak); images as base64 data URLs
//           in image_url parts; response_format json_schema when enabled.
//   gemini: POST <base_url>/models/<model>:generateContent (the native API); images or an mp4 as
//           inline_data parts; generationConfig.responseMimeType application/json + responseSchema.
//   replay: recorded replies from a JSON-lines file, for tests, demos and offline re-scoring.
//
// API keys are read from the environment variable named in the options when the client is created,
// sent only in request headers, and never logged or placed in statuses.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "core/arbiter/http_client.h"

namespace flare::arbiter {

struct MediaPart {
  std::string mime_type;  // "image/jpeg", "video/mp4"
  std::string data;       // raw bytes (encoded as base64 on the wire)
  std::string label;      // text sent just before the part, e.g. "Frame at step 40:"
};

struct ModelTurn {
  std::string role;  // "user" or "assistant"
  std::string text;
  std::vector<MediaPart> media;  // after the text
};

struct ModelRequest {
  std::string system;  // optional system instruction
  std::vector<ModelTurn> turns;
  std::string json_schema;  // a JSON schema for the reply (OpenAI dialect); empty: free text
  std::string gemini_schema;  // the same in Gemini's responseSchema dialect; empty: none
  std::string schema_name = "reply";
  double temperature = 0.0;
  int max_output_tokens = 1024;
  absl::Time deadline = absl::InfiniteFuture();
  // For the replay backend: which recorded replies to use.
  std::string replay_key;   // the episode id
  std::string replay_kind;  // "analysis" or "monitor"
};

struct ModelReply {
  std::string text;
  std::string finish_reason;  // as the API names it ("stop", "length", "STOP", "MAX_TOKENS", ...)
  int http_retries = 0;
};

class ModelClient {
 public:
  virtual ~ModelClient() = default;
  virtual std::string name() const = 0;
  virtual bool accepts_video() const { return false; }
  // The reply text. Transport failures keep HttpClient's codes; a 2xx reply that is not the API's
  // format is INTERNAL naming what is missing; a reply without text (blocked, empty) is UNAVAILABLE.
  virtual absl::StatusOr<ModelReply> Generate(const ModelRequest& request) = 0;
};

struct OpenAiOptions {
  std::string base_url = "https://api.openai.com/v1";
  std::string model = "gpt-4o";
  std::string api_key_env = "OPENAI_API_KEY";  // empty variable name or unset variable: no auth header
  bool json_schema = true;  // send response_format json_schema (turn off for servers without it)
  HttpClientOptions http;
};

struct GeminiOptions {
  std::string base_url = "https://generativelanguage.googleapis.com/v1beta";
  std::string model = "gemini-2.5-pro";
  std::string api_key_env = "GEMINI_API_KEY";
  bool response_schema = true;
  HttpClientOptions http;
};

absl::StatusOr<std::unique_ptr<ModelClient>> CreateOpenAiClient(const OpenAiOptions& options);
absl::StatusOr<std::unique_ptr<ModelClient>> CreateGeminiClient(const GeminiOptions& options);

// Replay file: one JSON object per line, {"episode_id": "...", "kind": "analysis" | "monitor",
// "response": "<reply text>"}; episode_id and kind may be omitted (then the line serves any
// request of that kind, in file order, after the keyed ones). Lines of one key are served in order,
// one per Generate call (so a re-ask gets the next line). NOT_FOUND when none is left.
absl::StatusOr<std::unique_ptr<ModelClient>> CreateReplayClient(const std::string& path);
absl::StatusOr<std::unique_ptr<ModelClient>> ParseReplayClient(const std::string& jsonl_text, const std::string& source);

// The request bodies, exposed for tests and the benchmark.
std::string OpenAiRequestBody(const OpenAiOptions& options, const ModelRequest& request);
std::string GeminiRequestBody(const GeminiOptions& options, const ModelRequest& request);

}  // namespace flare::arbiter
