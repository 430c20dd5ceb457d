// A local HTTP server that speaks the OpenAI chat-completions and the Gemini generateContent wire
// formats, answering from a script: each request takes the next scripted reply (HTTP status, headers,
// model text, delay). Requests are recorded (path, headers, parsed body) for wire-format checks.
// Test-only; used by the arbiter tests and the arbiter benchmark.
#pragma once

#include <httplib.h>

#include <chrono>
#include <deque>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

namespace flare::arbiter::testing {

struct ScriptedReply {
  int status = 200;
  std::string text;                 // the model's reply text (wrapped in the API's JSON on 200)
  std::string raw_body;             // when set, sent as is instead of the wrapped text
  std::vector<std::pair<std::string, std::string>> headers;
  int delay_ms = 0;
  std::string finish_reason = "";
};

struct RecordedRequest {
  std::string path;
  std::map<std::string, std::string> headers;
  nlohmann::json body;  // discarded when the body is not JSON
  std::string raw_body;
};

class FakeModelServer {
 public:
  FakeModelServer() {
    auto handler = [this](const httplib::Request& req, httplib::Response& res) { Handle(req, res); };
    server_.Post(R"(/v1/chat/completions)", handler);
    server_.Post(R"(/v1beta/models/([^/:]+):generateContent)", handler);
    server_.set_keep_alive_max_count(1000);
    server_.set_tcp_nodelay(true);  // otherwise Nagle + delayed ACKs add 40 ms per reply on loopback
    port_ = server_.bind_to_any_port("127.0.0.1");
    thread_ = std::thread([this] { server_.listen_after_bind(); });
    for (int i = 0; i < 200 && !server_.is_running(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ~FakeModelServer() {
    server_.stop();
    thread_.join();
  }

  std::string openai_base_url() const { return "http://127.0.0.1:" + std::to_string(port_) + "/v1"; }
  std::string gemini_base_url() const { return "http://127.0.0.1:" + std::to_string(port_) + "/v1beta"; }
  int port() const { return port_; }

  void Script(std::vector<ScriptedReply> replies) {
    std::lock_guard<std::mutex> lock(mu_);
    script_.assign(replies.begin(), replies.end());
  }
  // With no script left, every request gets this reply (for benchmarks).
  void SetDefault(ScriptedReply reply) {
    std::lock_guard<std::mutex> lock(mu_);
    default_ = reply;
    has_default_ = true;
  }
  std::vector<RecordedRequest> requests() const {
    std::lock_guard<std::mutex> lock(mu_);
    return requests_;
  }
  void set_record(bool record) { record_ = record; }

 private:
  void Handle(const httplib::Request& req, httplib::Response& res) {
    ScriptedReply reply;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (record_) {
        RecordedRequest r{req.path, {}, nlohmann::json::parse(req.body, nullptr, false), req.body};
        for (const auto& [k, v] : req.headers) r.headers[k] = v;
        requests_.push_back(std::move(r));
      }
      if (!script_.empty()) {
        reply = script_.front();
        script_.pop_front();
      } else if (has_default_) {
        reply = default_;
      } else {
        reply.status = 599;
        reply.raw_body = "{\"error\": \"no scripted reply left\"}";
      }
    }
    if (reply.delay_ms > 0) std::this_thread::sleep_for(std::chrono::milliseconds(reply.delay_ms));
    res.status = reply.status;
    for (const auto& [k, v] : reply.headers) res.set_header(k.c_str(), v);
    std::string body = reply.raw_body;
    if (body.empty()) {
      const bool gemini = req.path.find(":generateContent") != std::string::npos;
      if (reply.status != 200) {
        body = nlohmann::json{{"error", {{"code", reply.status}, {"message", "scripted error"}}}}.dump();
      } else if (gemini) {
        body = nlohmann::json{{"candidates",
                               {{{"content", {{"role", "model"}, {"parts", {{{"text", reply.text}}}}}},
                                 {"finishReason", reply.finish_reason.empty() ? "STOP" : reply.finish_reason}}}},
                              {"usageMetadata", {{"promptTokenCount", 10}, {"candidatesTokenCount", 10}}}}
                   .dump();
      } else {
        body = nlohmann::json{{"id", "chatcmpl-test"},
                              {"object", "chat.completion"},
                              {"choices",
                               {{{"index", 0},
                                 {"message", {{"role", "assistant"}, {"content", reply.text}}},
                                 {"finish_reason", reply.finish_reason.empty() ? "stop" : reply.finish_reason}}}}}
                   .dump();
      }
    }
    res.set_content(body, "application/json");
  }

  httplib::Server server_;
  int port_ = 0;
  std::thread thread_;
  mutable std::mutex mu_;
  std::deque<ScriptedReply> script_;
  ScriptedReply default_;
  bool has_default_ = false;
  std::vector<RecordedRequest> requests_;
  bool record_ = true;
};

}  // namespace flare::arbiter::testing
