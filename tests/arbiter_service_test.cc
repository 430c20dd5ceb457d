// ArbiterService over real gRPC: an in-process server on a loopback port with the oracle, an openai
// backend against a fake OpenAI server, and status codes, metrics and the Monitor stream checked.
#include "services/arbiter/arbiter_service.h"

#include <grpcpp/grpcpp.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <chrono>
#include <memory>

#include "core/arbiter/backends.h"
#include "tests/arbiter_fake_model_server.h"

namespace flare::services {
namespace {

using ::testing::HasSubstr;

std::unique_ptr<grpc::ClientContext> Context(int seconds = 60) {
  auto context = std::make_unique<grpc::ClientContext>();
  context->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(seconds));
  return context;
}

v1::EpisodeFrame PrivilegedFrame(int step, bool toppled) {
  v1::EpisodeFrame f;
  f.set_step(step);
  f.set_time_s(step * 0.05);
  auto* p = f.mutable_privileged();
  (*p->mutable_ood_predicates())["pod_toppled"] = toppled;
  (*p->mutable_ood_predicates())["pod_jammed"] = false;
  (*p->mutable_ood_predicates())["lid_closed_on_unseated_pod"] = false;
  auto* image = f.add_images();
  image->set_name("agentview_image");
  image->mutable_image()->set_width_px(8);
  image->mutable_image()->set_height_px(8);
  image->mutable_image()->set_rgb(std::string(8 * 8 * 3, '\x40'));
  return f;
}

class ArbiterServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto catalog = arbiter::TaskCatalog::Load();
    ASSERT_TRUE(catalog.ok()) << catalog.status();
    arbiter::BackendSettings settings;
    settings.openai.base_url = fake_.openai_base_url();
    settings.openai.api_key_env = "";
    settings.openai.http.retry.max_attempts = 2;
    settings.openai.http.retry.initial_backoff_s = 0.01;
    std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts;
    for (const std::string name : {"oracle", "openai"}) analysts[name] = arbiter::CreateAnalyst(name, settings, *catalog).value();
    auto service = ArbiterServiceImpl::Create({}, *catalog, std::move(analysts), registry_);
    ASSERT_TRUE(service.ok()) << service.status();
    service_ = *std::move(service);
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    ASSERT_NE(port, 0);
    stub_ = v1::ArbiterService::NewStub(grpc::CreateChannel("127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials()));
  }
  void TearDown() override { server_->Shutdown(); }

  v1::AnalyzeEpisodeRequest ToppledEpisode(const std::string& backend) {
    v1::AnalyzeEpisodeRequest r;
    r.mutable_context()->set_task_id("coffee_d0");
    r.set_backend(backend);
    r.set_episode_id("ep-1");
    for (int t = 0; t < 40; ++t) *r.add_frames() = PrivilegedFrame(t, t >= 25);
    return r;
  }

  arbiter::testing::FakeModelServer fake_;
  metrics::Registry registry_;
  std::unique_ptr<ArbiterServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<v1::ArbiterService::Stub> stub_;
};

TEST_F(ArbiterServiceTest, OracleAnalysisIsLabelledAsTheOracle) {
  v1::FailureAnalysis a;
  grpc::Status s = stub_->AnalyzeEpisode(Context().get(), ToppledEpisode(""), &a);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(a.recovery_strategy(), v1::RECOVERY_STRATEGY_RESET);
  EXPECT_EQ(a.reset_object(), "coffee_pod");
  EXPECT_EQ(a.failure_timestep(), 25);
  EXPECT_EQ(a.backend(), "oracle");
  EXPECT_TRUE(a.from_privileged_state());
  EXPECT_THAT(registry_.TextExposition(),
              HasSubstr("flare_arbiter_requests_total{backend=\"oracle\",method=\"analyze\",outcome=\"ok\"} 1"));
}

TEST_F(ArbiterServiceTest, BadRequestsGetExactCodes) {
  v1::FailureAnalysis a;
  EXPECT_EQ(stub_->AnalyzeEpisode(Context().get(), ToppledEpisode("claude-9"), &a).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::AnalyzeEpisodeRequest unknown_task = ToppledEpisode("oracle");
  unknown_task.mutable_context()->set_task_id("juggling");
  EXPECT_EQ(stub_->AnalyzeEpisode(Context().get(), unknown_task, &a).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::AnalyzeEpisodeRequest empty = ToppledEpisode("oracle");
  empty.clear_frames();
  grpc::Status s = stub_->AnalyzeEpisode(Context().get(), empty, &a);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("no frames"));
  v1::AnalyzeEpisodeRequest bad_image = ToppledEpisode("oracle");
  bad_image.mutable_frames(3)->mutable_images(0)->mutable_image()->set_rgb("short");
  s = stub_->AnalyzeEpisode(Context().get(), bad_image, &a);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("frame at step 3, image agentview_image: 8x8 pixels with 5 bytes"));
  v1::AnalyzeEpisodeRequest disordered = ToppledEpisode("oracle");
  disordered.mutable_frames(5)->set_step(1);
  s = stub_->AnalyzeEpisode(Context().get(), disordered, &a);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("not in step order"));
}

TEST_F(ArbiterServiceTest, ModelBackendOutcomesAreCounted) {
  arbiter::testing::ScriptedReply bad;
  bad.text = "I think the pod is fine";
  arbiter::testing::ScriptedReply error;
  error.status = 500;
  fake_.Script({bad, bad, error, error});
  v1::FailureAnalysis a;
  grpc::Status s = stub_->AnalyzeEpisode(Context().get(), ToppledEpisode("openai"), &a);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(a.recovery_strategy(), v1::RECOVERY_STRATEGY_UNDECIDED);
  EXPECT_THAT(a.undecided_reason(), HasSubstr("no JSON object"));
  EXPECT_FALSE(a.from_privileged_state());
  s = stub_->AnalyzeEpisode(Context().get(), ToppledEpisode("openai"), &a);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAVAILABLE);
  const std::string text = registry_.TextExposition();
  EXPECT_THAT(text, HasSubstr("flare_arbiter_requests_total{backend=\"openai\",method=\"analyze\",outcome=\"undecided\"} 1"));
  EXPECT_THAT(text, HasSubstr("flare_arbiter_requests_total{backend=\"openai\",method=\"analyze\",outcome=\"unavailable\"} 1"));
  EXPECT_THAT(text, HasSubstr("flare_arbiter_parse_failures_total{backend=\"openai\"} 2"));
  EXPECT_THAT(text, HasSubstr("flare_arbiter_request_seconds_bucket{backend=\"openai\",outcome=\"undecided\""));
}

v1::MonitorRequest ContextRequest(const std::string& backend, double period_s) {
  v1::MonitorRequest r;
  r.mutable_context()->mutable_task()->set_task_id("coffee_d0");
  r.mutable_context()->set_backend(backend);
  r.mutable_context()->set_period_s(period_s);
  return r;
}

v1::MonitorRequest FrameRequest(int step, bool toppled) {
  v1::MonitorRequest r;
  *r.mutable_frame() = PrivilegedFrame(step, toppled);
  return r;
}

TEST_F(ArbiterServiceTest, MonitorStreamsOracleVerdictsPerPeriodAndFollowsTheMode) {
  auto context = Context();
  auto stream = stub_->Monitor(context.get());
  ASSERT_TRUE(stream->Write(ContextRequest("oracle", 0.5)));
  std::vector<v1::Verdict> verdicts;
  std::thread reader([&] {
    v1::Verdict v;
    while (stream->Read(&v)) verdicts.push_back(v);
  });
  for (int t = 0; t < 60; ++t) {
    ASSERT_TRUE(stream->Write(FrameRequest(t, t >= 25 && t < 45)));
    if (t == 30) {
      v1::MonitorRequest mode;
      mode.mutable_mode()->set_active_reset_skill("coffee_pod");
      ASSERT_TRUE(stream->Write(mode));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  stream->WritesDone();
  reader.join();
  grpc::Status s = stream->Finish();
  ASSERT_TRUE(s.ok()) << s.error_message();
  ASSERT_GE(verdicts.size(), 3u);
  EXPECT_LE(verdicts.size(), 8u);  // about one per 10 steps, not one per frame
  bool saw_reset = false, saw_done = false;
  for (const auto& v : verdicts) {
    EXPECT_EQ(v.backend(), "oracle");
    EXPECT_TRUE(v.from_privileged_state());
    if (v.step() >= 25 && v.step() < 45) {
      EXPECT_EQ(v.reset_skill(), "coffee_pod") << v.step();
      saw_reset = true;
    }
    if (v.step() >= 45) {
      EXPECT_TRUE(v.scene_valid()) << v.step();
      EXPECT_EQ(v.active_reset_skill(), "coffee_pod");
      saw_done = v.scene_valid();
    }
  }
  EXPECT_TRUE(saw_reset);
  EXPECT_TRUE(saw_done);
}

TEST_F(ArbiterServiceTest, MonitorBackendFailureGivesAnUndecidedVerdict) {
  arbiter::testing::ScriptedReply error;
  error.status = 503;
  fake_.Script({error, error});
  auto context = Context();
  auto stream = stub_->Monitor(context.get());
  ASSERT_TRUE(stream->Write(ContextRequest("openai", 0.5)));
  ASSERT_TRUE(stream->Write(FrameRequest(0, false)));
  v1::Verdict v;
  ASSERT_TRUE(stream->Read(&v));
  EXPECT_TRUE(v.undecided());
  EXPECT_THAT(v.rationale(), HasSubstr("backend error: UNAVAILABLE"));
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(ArbiterServiceTest, MonitorRejectsAStreamWithoutContextOrOutOfOrder) {
  {
    auto context = Context();
    auto stream = stub_->Monitor(context.get());
    ASSERT_TRUE(stream->Write(FrameRequest(0, false)));
    stream->WritesDone();
    grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(), HasSubstr("must carry a MonitorContext"));
  }
  {
    auto context = Context();
    auto stream = stub_->Monitor(context.get());
    ASSERT_TRUE(stream->Write(ContextRequest("oracle", 100.0)));
    ASSERT_TRUE(stream->Write(FrameRequest(10, false)));
    stream->Write(FrameRequest(4, false));
    stream->WritesDone();
    v1::Verdict v;
    while (stream->Read(&v)) {
    }
    grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(), HasSubstr("frame step 4 comes after step 10"));
  }
  {
    auto context = Context();
    auto stream = stub_->Monitor(context.get());
    ASSERT_TRUE(stream->Write(ContextRequest("gpt-x", 0.5)));
    stream->WritesDone();
    EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::NOT_FOUND);
  }
}

}  // namespace
}  // namespace flare::services
