// The openai, gemini and replay backends end to end against local fake servers that speak the real
// wire formats: request shapes, reply shapes, re-asks, undecided results, retries and timeouts.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>

#include "absl/strings/escaping.h"
#include "absl/time/clock.h"
#include "core/arbiter/arbiter.h"
#include "core/arbiter/media.h"
#include "core/data/video_writer.h"
#include "tests/arbiter_fake_model_server.h"

namespace flare::arbiter {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using testing::FakeModelServer;
using testing::ScriptedReply;

constexpr char kKeyVar[] = "FLARE_TEST_MODEL_KEY";
constexpr char kSecret[] = "sk-test-secret-0123456789";

constexpr char kPodReset[] =
    R"({"failure_reason": "pod toppled", "recovery_strategy": "reset", "reset_object": "coffee_pod",
        "error_group": ["coffee_pod"], "failure_timestep": 42, "failure_description": "the pod fell over",
        "confidence": 0.9})";

std::shared_ptr<const TaskCatalog> Catalog() {
  static auto* catalog = new std::shared_ptr<const TaskCatalog>(TaskCatalog::Load().value());
  return *catalog;
}

sim::Image Checker(int step) {
  sim::Image im;
  im.width_px = im.height_px = 16;
  im.rgb.resize(16 * 16 * 3);
  for (size_t i = 0; i < im.rgb.size(); ++i) im.rgb[i] = static_cast<uint8_t>((i * 7 + step) % 251);
  return im;
}

Episode CoffeeEpisode(int steps = 100) {
  Episode e;
  e.episode_id = "ep-7";
  e.task.task_id = "coffee_d0";
  for (int t = 0; t < steps; t += 5) {
    Frame f;
    f.step = t;
    f.time_s = t * 0.05;
    f.images.push_back({"agentview_image", Checker(t), ""});
    e.frames.push_back(f);
  }
  e.num_steps = steps;
  return e;
}

HttpClientOptions FastHttp() {
  HttpClientOptions h;
  h.connect_timeout_s = 2;
  h.attempt_timeout_s = 5;
  h.retry.max_attempts = 3;
  h.retry.initial_backoff_s = 0.01;
  h.retry.max_backoff_s = 0.05;
  h.retry.seed = 11;
  return h;
}

class BackendTest : public ::testing::Test {
 protected:
  void SetUp() override { setenv(kKeyVar, kSecret, 1); }

  std::unique_ptr<Analyst> OpenAi(HttpClientOptions http = FastHttp(), bool schema = true) {
    OpenAiOptions o;
    o.base_url = server_.openai_base_url();
    o.model = "test-vlm";
    o.api_key_env = kKeyVar;
    o.json_schema = schema;
    o.http = http;
    auto client = CreateOpenAiClient(o);
    EXPECT_TRUE(client.ok()) << client.status();
    ModelAnalystOptions a;
    a.analysis_frames.max_frames = 4;
    return CreateModelAnalyst(Catalog(), *std::move(client), a);
  }
  std::unique_ptr<Analyst> Gemini(HttpClientOptions http = FastHttp()) {
    GeminiOptions o;
    o.base_url = server_.gemini_base_url();
    o.model = "gemini-test";
    o.api_key_env = kKeyVar;
    o.http = http;
    auto client = CreateGeminiClient(o);
    EXPECT_TRUE(client.ok()) << client.status();
    return CreateModelAnalyst(Catalog(), *std::move(client));
  }
  static ScriptedReply Text(std::string text) {
    ScriptedReply r;
    r.text = std::move(text);
    return r;
  }
  static ScriptedReply Status(int status, std::vector<std::pair<std::string, std::string>> headers = {}) {
    ScriptedReply r;
    r.status = status;
    r.headers = std::move(headers);
    return r;
  }

  FakeModelServer server_;
};

TEST_F(BackendTest, OpenAiWireFormatAndFencedReply) {
  server_.Script({Text(std::string("```json\n") + kPodReset + "\n```")});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->failure_timestep, 42);
  EXPECT_EQ(a->backend, "openai");
  EXPECT_FALSE(a->from_privileged_state);
  EXPECT_THAT(a->raw_response, HasSubstr("```json"));

  const auto requests = server_.requests();
  ASSERT_EQ(requests.size(), 1u);
  EXPECT_EQ(requests[0].path, "/v1/chat/completions");
  EXPECT_EQ(requests[0].headers.at("Authorization"), std::string("Bearer ") + kSecret);
  const auto& body = requests[0].body;
  EXPECT_EQ(body["model"], "test-vlm");
  EXPECT_EQ(body["temperature"], 0.0);
  EXPECT_EQ(body["response_format"]["type"], "json_schema");
  EXPECT_EQ(body["response_format"]["json_schema"]["name"], "failure_analysis");
  const auto& content = body["messages"][0]["content"];
  ASSERT_TRUE(content.is_array());
  EXPECT_EQ(content[0]["type"], "text");
  EXPECT_THAT(content[0]["text"].get<std::string>(), HasSubstr("coffee_machine_lid, coffee_pod"));
  int images = 0;
  for (const auto& part : content) {
    if (part["type"] != "image_url") continue;
    ++images;
    const std::string url = part["image_url"]["url"];
    ASSERT_THAT(url, ::testing::StartsWith("data:image/jpeg;base64,"));
    std::string jpeg;
    ASSERT_TRUE(absl::Base64Unescape(url.substr(23), &jpeg));
    auto decoded = DecodeJpeg(jpeg);
    ASSERT_TRUE(decoded.ok()) << decoded.status();
    EXPECT_EQ(decoded->width_px, 16);
  }
  EXPECT_EQ(images, 4);  // max_frames
}

TEST_F(BackendTest, OpenAiWithoutJsonSchemaSupportSendsNoResponseFormat) {
  server_.Script({Text(kPodReset)});
  ASSERT_TRUE(OpenAi(FastHttp(), false)->Analyze(CoffeeEpisode(), {}).ok());
  EXPECT_FALSE(server_.requests()[0].body.contains("response_format"));
}

TEST_F(BackendTest, ProsePreambleAndTrailer) {
  server_.Script({Text(std::string("Looking at frames 30-45 the pod tips over.\n") + kPodReset + "\nLet me know!")});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->model_calls, 1);
}

TEST_F(BackendTest, TruncatedReplyIsReaskedWithTheError) {
  server_.Script({Text("```json\n{\"failure_reason\": \"pod top"), Text(kPodReset)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  EXPECT_EQ(a->model_calls, 2);
  EXPECT_EQ(a->parse_failures, 1);
  const auto requests = server_.requests();
  ASSERT_EQ(requests.size(), 2u);
  const auto& messages = requests[1].body["messages"];
  ASSERT_EQ(messages.size(), 3u);
  EXPECT_EQ(messages[1]["role"], "assistant");
  EXPECT_THAT(messages[2]["content"].get<std::string>(), HasSubstr("truncated"));
}

TEST_F(BackendTest, InvalidEnumTwiceIsUndecided) {
  const std::string bad = R"({"recovery_strategy": "OOD-Reset_Required", "reset_object": "coffee_pod",
                              "failure_timestep": 3, "confidence": 0.7})";
  server_.Script({Text(bad), Text(bad)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kUndecided);
  EXPECT_THAT(a->undecided_reason, HasSubstr("it must be \"retry\" or \"reset\""));
  EXPECT_EQ(a->reset_object, "");
  EXPECT_EQ(a->model_calls, 2);
  EXPECT_EQ(a->parse_failures, 2);
}

TEST_F(BackendTest, ResetObjectOutsideTheListIsUndecided) {
  const std::string bad = R"({"recovery_strategy": "reset", "reset_object": "mug", "error_group": ["mug"],
                              "failure_timestep": 3, "confidence": 0.7})";
  server_.Script({Text(bad), Text(bad)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kUndecided);
  EXPECT_THAT(a->undecided_reason, HasSubstr("\"mug\""));
}

TEST_F(BackendTest, TimestepOutsideTheEpisodeIsReasked) {
  server_.Script({Text(R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 1234, "confidence": 0.4})"),
                  Text(R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 12, "confidence": 0.4})")});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kRetry);
  EXPECT_EQ(a->failure_timestep, 12);
}

TEST_F(BackendTest, TooManyRequestsThenSuccessHonoursRetryAfter) {
  server_.Script({Status(429, {{"Retry-After", "1"}}), Text(kPodReset)});
  const absl::Time start = absl::Now();
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  const double elapsed_s = absl::ToDoubleSeconds(absl::Now() - start);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->http_retries, 1);
  EXPECT_GE(elapsed_s, 0.95);  // waited for Retry-After, not the 10 ms backoff
  EXPECT_EQ(server_.requests().size(), 2u);
}

TEST_F(BackendTest, ServerErrorsExhaustTheRetries) {
  server_.Script({Status(500), Status(502), Status(503)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(a.status().message(), HasSubstr("HTTP 503 after 3 attempts"));
  EXPECT_EQ(server_.requests().size(), 3u);
}

TEST_F(BackendTest, OtherClientErrorsAreNotRetried) {
  server_.Script({Status(400), Text(kPodReset)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(server_.requests().size(), 1u);
}

TEST_F(BackendTest, TheApiKeyNeverAppearsInAStatus) {
  server_.Script({Status(401)});
  auto a = OpenAi()->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_THAT(std::string(a.status().message()), Not(HasSubstr(kSecret)));
}

TEST_F(BackendTest, SlowServerHitsTheAttemptTimeout) {
  HttpClientOptions http = FastHttp();
  http.attempt_timeout_s = 0.3;
  ScriptedReply slow = Text(kPodReset);
  slow.delay_ms = 1500;
  server_.Script({slow});
  auto a = OpenAi(http)->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_THAT(a.status().message(), HasSubstr("no complete reply within 0.3 s"));
}

TEST_F(BackendTest, RetryAfterBeyondTheCallersDeadlineFailsFast) {
  server_.Script({Status(429, {{"Retry-After", "30"}}), Text(kPodReset)});
  CallOptions call;
  call.deadline = absl::Now() + absl::Seconds(2);
  const absl::Time start = absl::Now();
  auto a = OpenAi()->Analyze(CoffeeEpisode(), call);
  EXPECT_EQ(a.status().code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_LT(absl::ToDoubleSeconds(absl::Now() - start), 1.0);
}

TEST_F(BackendTest, UnreachableServerIsUnavailable) {
  OpenAiOptions o;
  o.base_url = "http://127.0.0.1:1/v1";  // nothing listens on port 1
  o.http = FastHttp();
  auto analyst = CreateModelAnalyst(Catalog(), CreateOpenAiClient(o).value());
  auto a = analyst->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(BackendTest, GeminiWireFormatWithFrames) {
  server_.Script({Text(kPodReset)});
  auto a = Gemini()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->backend, "gemini");
  EXPECT_EQ(a->reset_object, "coffee_pod");
  const auto requests = server_.requests();
  ASSERT_EQ(requests.size(), 1u);
  EXPECT_EQ(requests[0].path, "/v1beta/models/gemini-test:generateContent");
  EXPECT_EQ(requests[0].headers.at("x-goog-api-key"), kSecret);
  const auto& body = requests[0].body;
  EXPECT_EQ(body["generationConfig"]["responseMimeType"], "application/json");
  EXPECT_EQ(body["generationConfig"]["responseSchema"]["type"], "OBJECT");
  const auto& parts = body["contents"][0]["parts"];
  int images = 0;
  for (const auto& p : parts) {
    if (p.contains("inline_data")) {
      EXPECT_EQ(p["inline_data"]["mime_type"], "image/jpeg");
      ++images;
    }
  }
  EXPECT_GT(images, 0);
}

TEST_F(BackendTest, GeminiSendsTheMp4Inline) {
  server_.Script({Text(kPodReset)});
  Episode e = CoffeeEpisode();
  e.video_mp4 = std::string("\x00\x00\x00\x18" "ftypmp42", 12);
  ASSERT_TRUE(Gemini()->Analyze(e, {}).ok());
  const nlohmann::json parts = server_.requests()[0].body["contents"][0]["parts"];
  bool video = false;
  for (const auto& p : parts) video = video || (p.contains("inline_data") && p["inline_data"]["mime_type"] == "video/mp4");
  EXPECT_TRUE(video);
  EXPECT_THAT(parts[0]["text"].get<std::string>(), HasSubstr("control steps 0 to 99 (a video)"));
}

TEST_F(BackendTest, GeminiServiceUnavailableThenSuccess) {
  server_.Script({Status(503), Text(kPodReset)});
  auto a = Gemini()->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->http_retries, 1);
}

TEST_F(BackendTest, GeminiBlockedPromptIsUnavailable) {
  ScriptedReply blocked;
  blocked.raw_body = R"({"promptFeedback": {"blockReason": "SAFETY"}})";
  server_.Script({blocked});
  auto a = Gemini()->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(a.status().message(), HasSubstr("SAFETY"));
}

TEST_F(BackendTest, OpenAiUndecodableMp4IsRejected) {
  Episode e = CoffeeEpisode();
  e.frames.clear();
  e.video_mp4 = "mp4";
  auto a = OpenAi()->Analyze(e, {});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(a.status().message(), HasSubstr("does not decode"));
}

TEST_F(BackendTest, OpenAiGetsAnMp4OnlyEpisodeAsKeyframes) {
  // A real H.264 mp4 of 60 frames, written by the project's video writer.
  const std::string path = ::testing::TempDir() + "/arbiter_only_video.mp4";
  {
    auto w = data::VideoWriter::Create(path, 32, 32, 20);
    ASSERT_TRUE(w.ok()) << w.status();
    for (int i = 0; i < 60; ++i) {
      sim::Image img;
      img.width_px = img.height_px = 32;
      img.rgb.assign(32 * 32 * 3, static_cast<uint8_t>(4 * i));
      ASSERT_TRUE((*w)->AddFrame(img).ok());
    }
    ASSERT_TRUE((*w)->Close().ok());
  }
  std::ifstream f(path, std::ios::binary);
  Episode e = CoffeeEpisode();
  e.frames.clear();
  e.num_steps = 60;
  e.video_mp4.assign(std::istreambuf_iterator<char>(f), {});
  auto frames = DecodeMp4Frames(e.video_mp4);
  ASSERT_TRUE(frames.ok()) << frames.status();
  EXPECT_EQ(frames->size(), 60u);
  EXPECT_EQ(frames->back().step, 59);
  server_.Script({Text(kPodReset)});
  auto a = OpenAi()->Analyze(e, {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->recovery_strategy, RecoveryStrategy::kReset);
  // The request carried keyframes as images, not a video.
  const auto requests = server_.requests();
  ASSERT_EQ(requests.size(), 1u);
  EXPECT_THAT(requests[0].raw_body, HasSubstr("data:image/jpeg;base64,"));
  EXPECT_THAT(requests[0].raw_body, ::testing::Not(HasSubstr("video/mp4")));
}

MonitorWindow CoffeeWindow() {
  MonitorWindow w;
  w.task.task_id = "coffee_d0";
  for (int t = 0; t < 3; ++t) {
    Frame f;
    f.step = 100 + t;
    f.time_s = f.step * 0.05;
    f.images.push_back({"agentview_image", Checker(t), ""});
    w.frames.push_back(f);
  }
  return w;
}

TEST_F(BackendTest, MonitorAnswerSentenceWithBold) {
  server_.Script({Text("The lid is shut but the pod sits on the rim.\n\nThe answer is **B**.")});
  auto v = OpenAi()->Judge(CoffeeWindow(), {});
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_EQ(v->option, "B");
  EXPECT_EQ(v->reset_skill, "coffee_machine_lid");
  EXPECT_FALSE(v->scene_valid);
  EXPECT_EQ(v->step, 102);
  const std::string prompt = server_.requests()[0].body["messages"][0]["content"][0]["text"];
  EXPECT_THAT(prompt, HasSubstr("A. Nothing is broken"));
  EXPECT_THAT(prompt, HasSubstr("C. The pod is toppled"));
  EXPECT_THAT(prompt, HasSubstr("one of A, B, C"));
}

TEST_F(BackendTest, MonitorInvalidLetterTwiceIsUndecided) {
  server_.Script({Text("The answer is E."), Text("I think it is fine.")});
  auto v = OpenAi()->Judge(CoffeeWindow(), {});
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_TRUE(v->undecided);
  EXPECT_EQ(v->option, "");
  EXPECT_THAT(v->rationale, HasSubstr("no answer letter"));
}

TEST_F(BackendTest, MonitorDuringAResetOffersResetDone) {
  server_.Script({Text("answer: (a)")});
  MonitorWindow w = CoffeeWindow();
  w.active_reset_skill = "coffee_pod";
  auto v = Gemini()->Judge(w, {});
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_TRUE(v->scene_valid);
  const std::string prompt = server_.requests()[0].body["contents"][0]["parts"][0]["text"];
  EXPECT_THAT(prompt, HasSubstr("A. The object that was being reset is usable again"));
  EXPECT_THAT(prompt, HasSubstr("Reset skill running now: coffee_pod"));
}

TEST_F(BackendTest, SelfConsistencyMajorityAtSampleTemperature) {
  const std::string retry = R"({"recovery_strategy": "retry", "reset_object": null, "failure_timestep": 5, "confidence": 0.6})";
  server_.Script({Text(kPodReset), Text(retry), Text(kPodReset)});
  CallOptions call;
  call.samples = 3;
  auto a = OpenAi()->Analyze(CoffeeEpisode(), call);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_NEAR(a->confidence, 0.9 * 2 / 3, 1e-9);
  EXPECT_EQ(a->model_calls, 3);
  for (const auto& r : server_.requests()) EXPECT_DOUBLE_EQ(r.body["temperature"].get<double>(), 0.7);
}

TEST(ReplayBackend, ServesKeyedRepliesInOrderThenUnkeyed) {
  const std::string file = ::testing::TempDir() + "/replay.jsonl";
  {
    std::ofstream out(file);
    out << nlohmann::json{{"episode_id", "ep-7"}, {"kind", "analysis"}, {"response", "not json"}}.dump() << "\n";
    out << nlohmann::json{{"episode_id", "ep-7"}, {"response", kPodReset}}.dump() << "\n";
    out << nlohmann::json{{"kind", "monitor"}, {"response", "The answer is C."}}.dump() << "\n";
  }
  auto analyst = CreateModelAnalyst(Catalog(), CreateReplayClient(file).value());
  auto a = analyst->Analyze(CoffeeEpisode(), {});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->backend, "replay");
  EXPECT_EQ(a->reset_object, "coffee_pod");
  EXPECT_EQ(a->model_calls, 2);  // the first reply failed and was re-asked
  auto v = analyst->Judge(CoffeeWindow(), {});
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_EQ(v->reset_skill, "coffee_pod");
  auto again = analyst->Analyze(CoffeeEpisode(), {});
  EXPECT_EQ(again.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(again.status().message(), HasSubstr("no recorded analysis reply left for episode \"ep-7\""));
}

TEST(ReplayBackend, MalformedLineIsRejectedWithItsNumber) {
  auto client = ParseReplayClient("{\"response\": \"x\"}\n{\"kind\": \"video\", \"response\": \"y\"}\n", "r.jsonl");
  EXPECT_EQ(client.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(client.status().message(), HasSubstr("r.jsonl:2"));
}

}  // namespace
}  // namespace flare::arbiter
