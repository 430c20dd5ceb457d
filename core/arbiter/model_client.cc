#include "core/arbiter/model_client.h"

#include <cstdlib>
#include <deque>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace flare::arbiter {
namespace {

using nlohmann::json;

std::string KeyFromEnv(const std::string& variable) {
  if (variable.empty()) return "";
  const char* value = std::getenv(variable.c_str());
  return value == nullptr ? "" : value;
}

std::string TrimSlash(std::string url) {
  while (!url.empty() && url.back() == '/') url.pop_back();
  return url;
}

absl::Status CheckBaseUrl(const std::string& url, const char* backend) {
  if (!absl::StartsWith(url, "http://") && !absl::StartsWith(url, "https://")) {
    return absl::InvalidArgumentError(absl::StrCat(backend, " base_url \"", RedactUrl(url), "\" must start with http:// or https://"));
  }
  return absl::OkStatus();
}

absl::StatusOr<json> ParseBody(const HttpResponse& response, const std::string& backend) {
  json j = json::parse(response.body, nullptr, false);
  if (j.is_discarded() || !j.is_object()) {
    return absl::InternalError(absl::StrCat(backend, ": the HTTP ", response.status, " reply is not a JSON object"));
  }
  return j;
}

// ---- OpenAI-compatible ----------------------------------------------------------------------

class OpenAiClient final : public ModelClient {
 public:
  OpenAiClient(OpenAiOptions options, std::string key)
      : options_(std::move(options)), key_(std::move(key)), http_(options_.http) {}
  std::string name() const override { return "openai"; }

  absl::StatusOr<ModelReply> Generate(const ModelRequest& request) override {
    HttpRequest http;
    http.url = TrimSlash(options_.base_url) + "/chat/completions";
    if (!key_.empty()) http.headers.push_back({"Authorization", "Bearer " + key_});
    http.body = OpenAiRequestBody(options_, request);
    http.deadline = request.deadline;
    int retries = 0;
    absl::StatusOr<HttpResponse> response = http_.Post(http, &retries);
    if (!response.ok()) return response.status();
    absl::StatusOr<json> j = ParseBody(*response, "openai");
    if (!j.ok()) return j.status();
    if (!j->contains("choices") || !(*j)["choices"].is_array() || (*j)["choices"].empty()) {
      return absl::InternalError("openai: the reply has no \"choices\"");
    }
    const json& choice = (*j)["choices"][0];
    if (!choice.contains("message") || !choice["message"].is_object()) {
      return absl::InternalError("openai: choices[0] has no \"message\"");
    }
    const json& message = choice["message"];
    ModelReply reply;
    reply.http_retries = retries;
    if (choice.contains("finish_reason") && choice["finish_reason"].is_string()) {
      reply.finish_reason = choice["finish_reason"].get<std::string>();
    }
    const json content = message.contains("content") ? message["content"] : json();
    if (content.is_string()) {
      reply.text = content.get<std::string>();
    } else if (content.is_array()) {  // some servers return content parts
      for (const auto& part : content) {
        if (part.is_object() && part.contains("text") && part["text"].is_string()) reply.text += part["text"].get<std::string>();
      }
    }
    if (reply.text.empty()) {
      const std::string refusal = message.contains("refusal") && message["refusal"].is_string()
                                      ? message["refusal"].get<std::string>() : "";
      return absl::UnavailableError(absl::StrCat("openai: the reply has no text (finish_reason \"", reply.finish_reason,
                                                 "\"", refusal.empty() ? "" : ", refusal: " + refusal, ")"));
    }
    return reply;
  }

 private:
  OpenAiOptions options_;
  std::string key_;
  HttpClient http_;
};

// ---- Gemini (native) ------------------------------------------------------------------------

class GeminiClient final : public ModelClient {
 public:
  GeminiClient(GeminiOptions options, std::string key)
      : options_(std::move(options)), key_(std::move(key)), http_(options_.http) {}
  std::string name() const override { return "gemini"; }
  bool accepts_video() const override { return true; }

  absl::StatusOr<ModelReply> Generate(const ModelRequest& request) override {
    HttpRequest http;
    http.url = absl::StrCat(TrimSlash(options_.base_url), "/models/", options_.model, ":generateContent");
    if (!key_.empty()) http.headers.push_back({"x-goog-api-key", key_});
    http.body = GeminiRequestBody(options_, request);
    http.deadline = request.deadline;
    int retries = 0;
    absl::StatusOr<HttpResponse> response = http_.Post(http, &retries);
    if (!response.ok()) return response.status();
    absl::StatusOr<json> j = ParseBody(*response, "gemini");
    if (!j.ok()) return j.status();
    ModelReply reply;
    reply.http_retries = retries;
    if (!j->contains("candidates") || !(*j)["candidates"].is_array() || (*j)["candidates"].empty()) {
      std::string block;
      if (j->contains("promptFeedback") && (*j)["promptFeedback"].contains("blockReason")) {
        block = (*j)["promptFeedback"]["blockReason"].dump();
      }
      return absl::UnavailableError(absl::StrCat("gemini: the reply has no candidates",
                                                 block.empty() ? "" : " (blockReason " + block + ")"));
    }
    const json& candidate = (*j)["candidates"][0];
    if (candidate.contains("finishReason") && candidate["finishReason"].is_string()) {
      reply.finish_reason = candidate["finishReason"].get<std::string>();
    }
    if (candidate.contains("content") && candidate["content"].contains("parts") &&
        candidate["content"]["parts"].is_array()) {
      for (const auto& part : candidate["content"]["parts"]) {
        if (part.contains("thought") && part["thought"].is_boolean() && part["thought"].get<bool>()) continue;
        if (part.contains("text") && part["text"].is_string()) reply.text += part["text"].get<std::string>();
      }
    }
    if (reply.text.empty()) {
      return absl::UnavailableError(absl::StrCat("gemini: the reply has no text (finishReason \"", reply.finish_reason, "\")"));
    }
    return reply;
  }

 private:
  GeminiOptions options_;
  std::string key_;
  HttpClient http_;
};

// ---- Replay ------------------------------------------------------------------------------------

class ReplayClient final : public ModelClient {
 public:
  using Queue = std::deque<std::string>;
  ReplayClient(std::map<std::pair<std::string, std::string>, Queue> keyed, std::map<std::string, Queue> any,
               std::string source)
      : keyed_(std::move(keyed)), any_(std::move(any)), source_(std::move(source)) {}
  std::string name() const override { return "replay"; }
  bool accepts_video() const override { return true; }

  absl::StatusOr<ModelReply> Generate(const ModelRequest& request) override {
    absl::MutexLock lock(&mu_);
    auto it = keyed_.find({request.replay_key, request.replay_kind});
    Queue* queue = nullptr;
    if (it != keyed_.end() && !it->second.empty()) queue = &it->second;
    if (queue == nullptr) {
      auto a = any_.find(request.replay_kind);
      if (a != any_.end() && !a->second.empty()) queue = &a->second;
    }
    if (queue == nullptr) {
      return absl::NotFoundError(absl::StrCat("replay ", source_, ": no recorded ", request.replay_kind,
                                              " reply left for episode \"", request.replay_key, "\""));
    }
    ModelReply reply;
    reply.text = queue->front();
    reply.finish_reason = "replay";
    queue->pop_front();
    return reply;
  }

 private:
  absl::Mutex mu_;
  std::map<std::pair<std::string, std::string>, Queue> keyed_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, Queue> any_ ABSL_GUARDED_BY(mu_);
  std::string source_;
};

}  // namespace

std::string OpenAiRequestBody(const OpenAiOptions& options, const ModelRequest& request) {
  json messages = json::array();
  if (!request.system.empty()) messages.push_back({{"role", "system"}, {"content", request.system}});
  for (const ModelTurn& turn : request.turns) {
    if (turn.media.empty()) {
      messages.push_back({{"role", turn.role}, {"content", turn.text}});
      continue;
    }
    json parts = json::array();
    if (!turn.text.empty()) parts.push_back({{"type", "text"}, {"text", turn.text}});
    for (const MediaPart& m : turn.media) {
      if (!m.label.empty()) parts.push_back({{"type", "text"}, {"text", m.label}});
      parts.push_back({{"type", "image_url"},
                       {"image_url", {{"url", absl::StrCat("data:", m.mime_type, ";base64,", absl::Base64Escape(m.data))}}}});
    }
    messages.push_back({{"role", turn.role}, {"content", parts}});
  }
  json body = {{"model", options.model},
               {"messages", messages},
               {"temperature", request.temperature},
               {"max_tokens", request.max_output_tokens}};
  if (options.json_schema && !request.json_schema.empty()) {
    json schema = json::parse(request.json_schema, nullptr, false);
    if (!schema.is_discarded()) {
      body["response_format"] = {{"type", "json_schema"},
                                 {"json_schema", {{"name", request.schema_name}, {"schema", schema}, {"strict", false}}}};
    }
  }
  return body.dump();
}

std::string GeminiRequestBody(const GeminiOptions& options, const ModelRequest& request) {
  json contents = json::array();
  for (const ModelTurn& turn : request.turns) {
    json parts = json::array();
    if (!turn.text.empty()) parts.push_back({{"text", turn.text}});
    for (const MediaPart& m : turn.media) {
      if (!m.label.empty()) parts.push_back({{"text", m.label}});
      parts.push_back({{"inline_data", {{"mime_type", m.mime_type}, {"data", absl::Base64Escape(m.data)}}}});
    }
    contents.push_back({{"role", turn.role == "assistant" ? "model" : "user"}, {"parts", parts}});
  }
  json config = {{"temperature", request.temperature}, {"maxOutputTokens", request.max_output_tokens}};
  if (options.response_schema && !request.gemini_schema.empty()) {
    json schema = json::parse(request.gemini_schema, nullptr, false);
    if (!schema.is_discarded()) {
      config["responseMimeType"] = "application/json";
      config["responseSchema"] = schema;
    }
  }
  json body = {{"contents", contents}, {"generationConfig", config}};
  if (!request.system.empty()) body["systemInstruction"] = {{"parts", {{{"text", request.system}}}}};
  return body.dump();
}

absl::StatusOr<std::unique_ptr<ModelClient>> CreateOpenAiClient(const OpenAiOptions& options) {
  if (auto st = CheckBaseUrl(options.base_url, "openai"); !st.ok()) return st;
  if (options.model.empty()) return absl::InvalidArgumentError("openai: model is empty");
  if (auto st = ValidateHttpClientOptions(options.http); !st.ok()) return st;
  return std::unique_ptr<ModelClient>(new OpenAiClient(options, KeyFromEnv(options.api_key_env)));
}

absl::StatusOr<std::unique_ptr<ModelClient>> CreateGeminiClient(const GeminiOptions& options) {
  if (auto st = CheckBaseUrl(options.base_url, "gemini"); !st.ok()) return st;
  if (options.model.empty()) return absl::InvalidArgumentError("gemini: model is empty");
  if (auto st = ValidateHttpClientOptions(options.http); !st.ok()) return st;
  return std::unique_ptr<ModelClient>(new GeminiClient(options, KeyFromEnv(options.api_key_env)));
}

absl::StatusOr<std::unique_ptr<ModelClient>> ParseReplayClient(const std::string& text, const std::string& source) {
  std::map<std::pair<std::string, std::string>, ReplayClient::Queue> keyed;
  std::map<std::string, ReplayClient::Queue> any;
  std::istringstream in(text);
  std::string line;
  int number = 0, count = 0;
  while (std::getline(in, line)) {
    ++number;
    if (absl::StripAsciiWhitespace(line).empty()) continue;
    const json j = json::parse(line, nullptr, false);
    const std::string where = absl::StrCat(source, ":", number);
    if (j.is_discarded() || !j.is_object()) return absl::InvalidArgumentError(absl::StrCat(where, ": not a JSON object"));
    if (!j.contains("response") || !j["response"].is_string()) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": \"response\" must be a string"));
    }
    std::string kind = "analysis";
    if (j.contains("kind")) {
      if (!j["kind"].is_string() || (j["kind"] != "analysis" && j["kind"] != "monitor")) {
        return absl::InvalidArgumentError(absl::StrCat(where, ": \"kind\" is ", j["kind"].dump(),
                                                       "; it must be \"analysis\" or \"monitor\""));
      }
      kind = j["kind"].get<std::string>();
    }
    const std::string response = j["response"].get<std::string>();
    if (j.contains("episode_id")) {
      if (!j["episode_id"].is_string()) return absl::InvalidArgumentError(absl::StrCat(where, ": \"episode_id\" must be a string"));
      keyed[{j["episode_id"].get<std::string>(), kind}].push_back(response);
    } else {
      any[kind].push_back(response);
    }
    ++count;
  }
  if (count == 0) return absl::InvalidArgumentError(absl::StrCat(source, ": no recorded replies"));
  return std::unique_ptr<ModelClient>(new ReplayClient(std::move(keyed), std::move(any), source));
}

absl::StatusOr<std::unique_ptr<ModelClient>> CreateReplayClient(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("replay file ", path, " cannot be opened"));
  std::stringstream ss;
  ss << in.rdbuf();
  return ParseReplayClient(ss.str(), path);
}

}  // namespace flare::arbiter
