// SimService over real gRPC: an in-process server on a loopback port, the real core Env behind it.
#include "services/sim/sim_service.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <grpcpp/grpcpp.h>
#include <gmock/gmock.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "core/common/paths.h"
#include "services/common/metrics.h"

namespace flare::services {
namespace {

using ::testing::AllOf;
using ::testing::Contains;
using ::testing::HasSubstr;

constexpr char kTask[] = "stack_d0";
constexpr double kControlPeriod_s = 0.05;

std::string TaskConfigDir() { return flare::ProjectRoot() + "/configs/tasks"; }

// Every call gets a deadline, as production clients must.
std::unique_ptr<grpc::ClientContext> Context() {
  auto context = std::make_unique<grpc::ClientContext>();
  context->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  return context;
}

v1::Action MakeAction(std::vector<double> values) {
  v1::Action action;
  for (double v : values) action.add_values(v);
  return action;
}

// A small, deterministic, varied action sequence inside [-1, 1].
std::vector<v1::Action> WavyActions(int count, int phase) {
  std::vector<v1::Action> actions;
  for (int t = 0; t < count; ++t) {
    const double s = std::sin(0.7 * (t + phase));
    actions.push_back(MakeAction({0.3 * s, -0.2 * s, 0.1, 0.05 * s, 0.0, -0.05, t % 2 == 0 ? -1.0 : 1.0}));
  }
  return actions;
}

struct StreamResult {
  std::vector<v1::StepResponse> responses;
  grpc::Status status;
};

// Sends the actions in order over one Step stream, reading each response before the next write.
StreamResult StepOverStream(v1::SimService::Stub& stub, const std::string& session_id,
                            const std::vector<v1::Action>& actions) {
  StreamResult result;
  auto context = Context();
  auto stream = stub.Step(context.get());
  for (const v1::Action& action : actions) {
    v1::StepRequest request;
    request.set_session_id(session_id);
    *request.mutable_action() = action;
    if (!stream->Write(request)) break;
    v1::StepResponse response;
    if (!stream->Read(&response)) break;
    result.responses.push_back(std::move(response));
  }
  stream->WritesDone();
  result.status = stream->Finish();
  return result;
}

// GET http://127.0.0.1:<port><path> over a plain socket; returns the whole response, headers included.
std::string HttpGet(int port, const std::string& path) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return "";
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<uint16_t>(port));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string response;
  if (connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0) {
    const std::string request = absl::StrCat("GET ", path, " HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n");
    if (send(fd, request.data(), request.size(), 0) == static_cast<ssize_t>(request.size())) {
      char buffer[4096];
      ssize_t n = 0;
      while ((n = recv(fd, buffer, sizeof(buffer), 0)) > 0) response.append(buffer, static_cast<size_t>(n));
    }
  }
  close(fd);
  return response;
}

class SimServiceTest : public ::testing::Test {
 protected:
  // Starts a fresh server; max_message_bytes < 0 keeps gRPC's default limit.
  void StartServer(int max_sessions = 64, int max_message_bytes = -1) {
    SimServiceOptions options;
    options.config_dir = TaskConfigDir();
    options.max_sessions = max_sessions;
    registry_ = std::make_unique<metrics::Registry>();
    absl::StatusOr<std::unique_ptr<SimServiceImpl>> service = SimServiceImpl::Create(options, *registry_);
    ASSERT_TRUE(service.ok()) << service.status();
    service_ = std::move(service).value();

    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    if (max_message_bytes >= 0) builder.SetMaxReceiveMessageSize(max_message_bytes);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    ASSERT_NE(server_, nullptr);
    ASSERT_GT(port, 0);
    stub_ = v1::SimService::NewStub(
        grpc::CreateChannel(absl::StrCat("127.0.0.1:", port), grpc::InsecureChannelCredentials()));
  }

  void TearDown() override {
    stub_.reset();
    if (server_ != nullptr) server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    server_.reset();
    service_.reset();
    registry_.reset();
  }

  std::string CreateSession(const std::string& task_id = kTask, bool render_images = false) {
    v1::CreateSessionRequest request;
    request.set_task_id(task_id);
    request.set_render_images(render_images);
    request.set_image_width_px(32);
    request.set_image_height_px(32);
    v1::CreateSessionResponse response;
    const grpc::Status status = stub_->CreateSession(Context().get(), request, &response);
    EXPECT_TRUE(status.ok()) << status.error_message();
    return response.session_id();
  }

  grpc::Status Reset(const std::string& session_id, uint64_t seed, v1::Observation* observation = nullptr) {
    v1::ResetRequest request;
    request.set_session_id(session_id);
    request.set_seed(seed);
    v1::ResetResponse response;
    grpc::Status status = stub_->Reset(Context().get(), request, &response);
    if (observation != nullptr) *observation = response.observation();
    return status;
  }

  grpc::Status SetState(const std::string& session_id, const std::vector<double>& values,
                        v1::SetStateResponse* response) {
    v1::SetStateRequest request;
    request.set_session_id(session_id);
    request.mutable_state()->set_layout(v1::STATE_LAYOUT_FULL);
    for (double v : values) request.mutable_state()->add_values(v);
    return stub_->SetState(Context().get(), request, response);
  }

  std::unique_ptr<metrics::Registry> registry_;
  std::unique_ptr<SimServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<v1::SimService::Stub> stub_;
};

TEST_F(SimServiceTest, ListTasksReturnsTaskIdsSorted) {
  StartServer();
  v1::ListTasksResponse response;
  const grpc::Status status = stub_->ListTasks(Context().get(), v1::ListTasksRequest(), &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  std::vector<std::string> ids;
  for (const v1::TaskInfo& task : response.tasks()) ids.push_back(task.task_id());
  EXPECT_THAT(ids, Contains(kTask));
  EXPECT_TRUE(std::is_sorted(ids.begin(), ids.end()));
  for (const v1::TaskInfo& task : response.tasks()) {
    if (task.task_id() == kTask) {
      EXPECT_FALSE(task.instruction().empty());
      EXPECT_GT(task.horizon_steps(), 0);
    }
  }
}

TEST_F(SimServiceTest, CreateResetAndStepOverStreamAdvanceTime) {
  StartServer();
  v1::CreateSessionRequest create;
  create.set_task_id(kTask);
  v1::CreateSessionResponse created;
  ASSERT_TRUE(stub_->CreateSession(Context().get(), create, &created).ok());
  EXPECT_FALSE(created.session_id().empty());
  EXPECT_GT(created.state_size(), 0);
  EXPECT_DOUBLE_EQ(created.control_period_s(), kControlPeriod_s);
  EXPECT_EQ(service_->active_sessions(), 1);

  v1::Observation initial;
  ASSERT_TRUE(Reset(created.session_id(), /*seed=*/3, &initial).ok());
  EXPECT_EQ(initial.step(), 0);
  ASSERT_EQ(initial.low_dim().count("robot0_eef_pos"), 1u);
  EXPECT_EQ(initial.low_dim().at("robot0_eef_pos").values_size(), 3);
  EXPECT_EQ(initial.images_size(), 0);  // render_images was not asked for

  const StreamResult result = StepOverStream(*stub_, created.session_id(), WavyActions(3, 0));
  ASSERT_TRUE(result.status.ok()) << result.status.error_message();
  ASSERT_EQ(result.responses.size(), 3u);
  double previous_time_s = initial.time_s();
  for (size_t i = 0; i < result.responses.size(); ++i) {
    const v1::Observation& obs = result.responses[i].observation();
    EXPECT_EQ(obs.step(), static_cast<int>(i) + 1);
    EXPECT_NEAR(obs.time_s() - previous_time_s, kControlPeriod_s, 1e-9);
    previous_time_s = obs.time_s();
    EXPECT_FALSE(result.responses[i].done());
  }
}

TEST_F(SimServiceTest, ObservationsIncludeImagesOfTheRequestedSizeWhenRendering) {
  StartServer();
  v1::CreateSessionRequest create;
  create.set_task_id(kTask);
  create.set_render_images(true);
  create.set_image_width_px(32);
  create.set_image_height_px(24);
  v1::CreateSessionResponse created;
  ASSERT_TRUE(stub_->CreateSession(Context().get(), create, &created).ok());
  v1::Observation obs;
  ASSERT_TRUE(Reset(created.session_id(), 1, &obs).ok());
  ASSERT_GT(obs.images_size(), 0);
  for (const v1::NamedImage& named : obs.images()) {
    EXPECT_EQ(named.image().width_px(), 32) << named.name();
    EXPECT_EQ(named.image().height_px(), 24) << named.name();
    EXPECT_EQ(named.image().rgb().size(), 32u * 24u * 3u) << named.name();
  }
}

TEST_F(SimServiceTest, RenderReturnsImageOfRequestedSize) {
  StartServer();
  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 1).ok());
  v1::RenderRequest request;
  request.set_session_id(session_id);
  request.set_camera("agentview");
  request.set_width_px(40);
  request.set_height_px(30);
  v1::RenderResponse response;
  const grpc::Status status = stub_->Render(Context().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(response.image().width_px(), 40);
  EXPECT_EQ(response.image().height_px(), 30);
  EXPECT_EQ(response.image().rgb().size(), 40u * 30u * 3u);
}

TEST_F(SimServiceTest, UnknownTaskIsNotFound) {
  StartServer();
  v1::CreateSessionRequest request;
  request.set_task_id("no_such_task");
  v1::CreateSessionResponse response;
  const grpc::Status status = stub_->CreateSession(Context().get(), request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_THAT(status.error_message(), AllOf(HasSubstr("no_such_task"), HasSubstr(kTask)));
  EXPECT_EQ(service_->active_sessions(), 0);
}

TEST_F(SimServiceTest, UnknownSessionIsNotFound) {
  StartServer();
  const grpc::Status reset = Reset("0123456789abcdef", 1);
  EXPECT_EQ(reset.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_THAT(reset.error_message(), HasSubstr("0123456789abcdef"));

  const StreamResult step = StepOverStream(*stub_, "0123456789abcdef", WavyActions(1, 0));
  EXPECT_EQ(step.status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_TRUE(step.responses.empty());
}

TEST_F(SimServiceTest, ClosedSessionIsNotFound) {
  StartServer();
  const std::string session_id = CreateSession();
  v1::CloseSessionRequest close;
  close.set_session_id(session_id);
  v1::CloseSessionResponse closed;
  ASSERT_TRUE(stub_->CloseSession(Context().get(), close, &closed).ok());
  EXPECT_EQ(service_->active_sessions(), 0);
  EXPECT_EQ(Reset(session_id, 1).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(stub_->CloseSession(Context().get(), close, &closed).error_code(), grpc::StatusCode::NOT_FOUND);
}

TEST_F(SimServiceTest, NanActionIsInvalidArgumentAndNotApplied) {
  StartServer();
  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 5).ok());
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<v1::Action> actions = WavyActions(1, 0);
  actions.push_back(MakeAction({0, 0, nan, 0, 0, 0, -1}));

  const StreamResult bad = StepOverStream(*stub_, session_id, actions);
  EXPECT_EQ(bad.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(absl::AsciiStrToLower(bad.status.error_message()), HasSubstr("nan"));
  EXPECT_EQ(bad.responses.size(), 1u);  // the valid action before it was answered

  // The server and the session survive: a new stream continues from step 1, as the NaN was not applied.
  const StreamResult good = StepOverStream(*stub_, session_id, WavyActions(1, 1));
  ASSERT_TRUE(good.status.ok()) << good.status.error_message();
  ASSERT_EQ(good.responses.size(), 1u);
  EXPECT_EQ(good.responses[0].observation().step(), 2);
}

TEST_F(SimServiceTest, WrongActionLengthIsInvalidArgument) {
  StartServer();
  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 5).ok());
  const StreamResult result = StepOverStream(*stub_, session_id, {MakeAction({0, 0, 0, 0, 0, 0})});
  EXPECT_EQ(result.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(result.status.error_message(), HasSubstr("action has 6 values"));
}

TEST_F(SimServiceTest, ImageSizeOutOfRangeIsInvalidArgument) {
  StartServer();
  v1::CreateSessionRequest create;
  create.set_task_id(kTask);
  create.set_image_width_px(2048);
  v1::CreateSessionResponse created;
  const grpc::Status too_wide = stub_->CreateSession(Context().get(), create, &created);
  EXPECT_EQ(too_wide.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(too_wide.error_message(), HasSubstr("image_width_px = 2048"));
  EXPECT_EQ(service_->active_sessions(), 0);

  const std::string session_id = CreateSession();
  v1::RenderRequest render;
  render.set_session_id(session_id);
  render.set_camera("agentview");
  render.set_width_px(64);
  render.set_height_px(-1);
  v1::RenderResponse rendered;
  const grpc::Status negative = stub_->Render(Context().get(), render, &rendered);
  EXPECT_EQ(negative.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(negative.error_message(), HasSubstr("height_px = -1"));
}

TEST_F(SimServiceTest, StateOfWrongSizeIsInvalidArgument) {
  StartServer();
  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 5).ok());
  v1::SetStateResponse response;
  const grpc::Status status = SetState(session_id, std::vector<double>(17, 0.0), &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("17"));  // Env::SetState's message, which quotes the size
}

TEST_F(SimServiceTest, NonFiniteStateIsInvalidArgument) {
  StartServer();
  v1::CreateSessionRequest create;
  create.set_task_id(kTask);
  v1::CreateSessionResponse created;
  ASSERT_TRUE(stub_->CreateSession(Context().get(), create, &created).ok());
  std::vector<double> state(created.state_size(), 0.0);
  state[1] = std::numeric_limits<double>::infinity();
  v1::SetStateResponse response;
  const grpc::Status status = SetState(created.session_id(), state, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("state value 1 is inf"));
}

TEST_F(SimServiceTest, InjectFaultWithoutKindIsInvalidArgument) {
  StartServer();
  const std::string session_id = CreateSession();
  v1::InjectFaultRequest request;
  request.set_session_id(session_id);
  v1::InjectFaultResponse response;
  const grpc::Status status = stub_->InjectFault(Context().get(), request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("FAULT_KIND_UNSPECIFIED"));
}

TEST_F(SimServiceTest, TooManySessionsIsResourceExhausted) {
  StartServer(/*max_sessions=*/2);
  const std::string first = CreateSession();
  CreateSession();
  v1::CreateSessionRequest request;
  request.set_task_id(kTask);
  v1::CreateSessionResponse response;
  const grpc::Status status = stub_->CreateSession(Context().get(), request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(status.error_message(), HasSubstr("maximum of 2 sessions"));

  // Closing one frees its slot.
  v1::CloseSessionRequest close;
  close.set_session_id(first);
  v1::CloseSessionResponse closed;
  ASSERT_TRUE(stub_->CloseSession(Context().get(), close, &closed).ok());
  EXPECT_TRUE(stub_->CreateSession(Context().get(), request, &response).ok());
}

TEST_F(SimServiceTest, StateRoundTripGivesIdenticalObservations) {
  StartServer();
  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 11).ok());
  ASSERT_TRUE(StepOverStream(*stub_, session_id, WavyActions(3, 0)).status.ok());

  v1::GetStateRequest get;
  get.set_session_id(session_id);
  v1::GetStateResponse saved;
  ASSERT_TRUE(stub_->GetState(Context().get(), get, &saved).ok());
  EXPECT_EQ(saved.state().layout(), v1::STATE_LAYOUT_FULL);

  const std::vector<v1::Action> continuation = WavyActions(4, 3);
  const StreamResult first = StepOverStream(*stub_, session_id, continuation);
  ASSERT_TRUE(first.status.ok()) << first.status.error_message();

  v1::SetStateResponse restored;
  const std::vector<double> values(saved.state().values().begin(), saved.state().values().end());
  ASSERT_TRUE(SetState(session_id, values, &restored).ok());
  EXPECT_EQ(restored.observation().step(), 3);
  const StreamResult second = StepOverStream(*stub_, session_id, continuation);
  ASSERT_TRUE(second.status.ok()) << second.status.error_message();

  ASSERT_EQ(first.responses.size(), continuation.size());
  ASSERT_EQ(second.responses.size(), continuation.size());
  for (size_t i = 0; i < continuation.size(); ++i) {
    EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(first.responses[i].observation(),
                                                                   second.responses[i].observation()))
        << "step " << i << ":\n" << first.responses[i].observation().DebugString() << "vs\n"
        << second.responses[i].observation().DebugString();
  }
}

TEST_F(SimServiceTest, PrivilegedStateHasEveryObjectPose) {
  StartServer();
  v1::CreateSessionRequest create;
  create.set_task_id(kTask);
  v1::CreateSessionResponse created;
  ASSERT_TRUE(stub_->CreateSession(Context().get(), create, &created).ok());
  ASSERT_TRUE(Reset(created.session_id(), 2).ok());
  v1::GetPrivilegedStateRequest request;
  request.set_session_id(created.session_id());
  v1::GetPrivilegedStateResponse response;
  const grpc::Status status = stub_->GetPrivilegedState(Context().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  ASSERT_GT(created.object_names_size(), 0);
  for (const std::string& object : created.object_names()) {
    EXPECT_EQ(response.state().object_poses_world().count(object), 1u) << object;
  }
  EXPECT_FALSE(response.state().success());
}

// Each session renders too, so that offscreen contexts are exercised from several server threads.
TEST_F(SimServiceTest, ConcurrentSessionsStepIndependently) {
  StartServer();
  constexpr int kSessions = 4;
  constexpr int kSteps = 5;
  std::vector<std::string> ids;
  for (int i = 0; i < kSessions; ++i) {
    ids.push_back(CreateSession(kTask, /*render_images=*/true));
    ASSERT_TRUE(Reset(ids.back(), static_cast<uint64_t>(i)).ok());
  }
  std::vector<StreamResult> results(kSessions);
  std::vector<std::thread> threads;
  for (int i = 0; i < kSessions; ++i) {
    threads.emplace_back([&, i] { results[i] = StepOverStream(*stub_, ids[i], WavyActions(kSteps, i)); });
  }
  for (std::thread& thread : threads) thread.join();
  for (int i = 0; i < kSessions; ++i) {
    ASSERT_TRUE(results[i].status.ok()) << results[i].status.error_message();
    ASSERT_EQ(results[i].responses.size(), static_cast<size_t>(kSteps));
    EXPECT_EQ(results[i].responses.back().observation().step(), kSteps);
    EXPECT_GT(results[i].responses.back().observation().images_size(), 0);
  }
}

TEST_F(SimServiceTest, OversizedMessageIsResourceExhausted) {
  StartServer(/*max_sessions=*/64, /*max_message_bytes=*/1024);
  const std::string session_id = CreateSession();
  v1::SetStateResponse response;
  const grpc::Status status = SetState(session_id, std::vector<double>(1000, 0.0), &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(status.error_message(), HasSubstr("larger than max"));
  // Small requests still pass.
  EXPECT_TRUE(Reset(session_id, 1).ok());
}

TEST_F(SimServiceTest, MetricsEndpointCountsSteps) {
  StartServer();
  absl::StatusOr<std::unique_ptr<metrics::Exposer>> exposer = metrics::Exposer::Start("127.0.0.1:0");
  ASSERT_TRUE(exposer.ok()) << exposer.status();
  (*exposer)->Serve(*registry_);
  ASSERT_GT((*exposer)->port(), 0);

  const std::string session_id = CreateSession();
  ASSERT_TRUE(Reset(session_id, 1).ok());
  ASSERT_TRUE(StepOverStream(*stub_, session_id, WavyActions(3, 0)).status.ok());

  const std::string page = HttpGet((*exposer)->port(), "/metrics");
  EXPECT_THAT(page, HasSubstr("200 OK"));
  EXPECT_THAT(page, HasSubstr(absl::StrCat("flare_sim_steps_total{task=\"", kTask, "\"} 3")));
  EXPECT_THAT(page, HasSubstr(absl::StrCat("flare_sim_step_seconds_count{task=\"", kTask, "\"} 3")));
  EXPECT_THAT(page, HasSubstr("flare_sim_active_sessions 1"));
  EXPECT_THAT(page, HasSubstr("flare_sim_render_seconds_count 0"));
  EXPECT_THAT(page, ::testing::Not(HasSubstr(session_id)));  // no session ids in labels
}

}  // namespace
}  // namespace flare::services
