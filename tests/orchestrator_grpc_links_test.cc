// The orchestrator's gRPC monitor link against a real gRPC server on loopback whose Monitor stream
// takes frames and never answers: the episode's end must unblock a Judge waiting for a verdict.
#include "services/orchestrator/grpc_links.h"
#include "services/orchestrator/farm_setup.h"

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <future>
#include <thread>

#include "flare/v1/arbiter.grpc.pb.h"

namespace flare::orch {
namespace {

// Reads the stream until the client cancels or closes it; answers nothing.
class SilentArbiter final : public v1::ArbiterService::Service {
 public:
  grpc::Status Monitor(grpc::ServerContext* ctx,
                       grpc::ServerReaderWriter<v1::Verdict, v1::MonitorRequest>* stream) override {
    v1::MonitorRequest r;
    while (!ctx->IsCancelled() && stream->Read(&r)) {
      if (r.has_frame()) ++frames;
    }
    return grpc::Status::OK;
  }
  std::atomic<int> frames{0};
};

class GrpcMonitorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    grpc::ServerBuilder b;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    b.RegisterService(&arbiter_);
    server_ = b.BuildAndStart();
    ASSERT_NE(server_, nullptr);
    ASSERT_GT(port_, 0);
  }
  void TearDown() override { server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2)); }
  std::string Address() const { return "127.0.0.1:" + std::to_string(port_); }

  SilentArbiter arbiter_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

MonitorQuery Frame(int step) {
  MonitorQuery q;
  q.task_id = "coffee_d0";
  q.frame.step = step;
  q.frame.ood_predicates["pod_toppled"] = false;
  return q;
}

// The episode ends while Judge waits for its verdict, many times over: Judge returns an error
// (never a verdict it did not get), and the link is neither used after close nor left blocked.
TEST_F(GrpcMonitorTest, EndingTheEpisodeUnblocksAJudgeWaitingForItsVerdict) {
  for (int round = 0; round < 25; ++round) {
    absl::StatusOr<std::unique_ptr<MonitorLink>> link = ConnectMonitor(Address(), "oracle");
    ASSERT_TRUE(link.ok()) << link.status();
    std::future<absl::StatusOr<MonitorVerdict>> judged =
        std::async(std::launch::async, [&] { return (*link)->Judge(Frame(round)); });
    // Let the frame reach the server (varying how far the call got when the episode ends).
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (arbiter_.frames.load() <= round && std::chrono::steady_clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::microseconds(200 * (round % 5)));
    }
    (*link)->EndEpisode();
    ASSERT_EQ(judged.wait_for(std::chrono::seconds(5)), std::future_status::ready) << "round " << round;
    absl::StatusOr<MonitorVerdict> v = judged.get();
    EXPECT_EQ(v.status().code(), absl::StatusCode::kCancelled) << "round " << round << ": " << v.status();
  }
}

// Table 3's "reset only" on the oracle side: the base task adapter, every reset skill, and the oracle
// in-process (no MLLM address needed).
TEST(FarmSetupTest, OracleResetOnlyTakesTheBaseAdapterTheResetSkillsAndTheOracle) {
  const std::vector<std::string> ids = {"coffee_d0", "coffee_d0_noperturb", "coffee_d0_reset_coffee_pod"};
  absl::StatusOr<Method> m = ParseMethod("oracle_reset_only");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(*m, Method::kOracleResetOnly);
  EXPECT_STREQ(MethodName(*m), "oracle_reset_only");
  EXPECT_TRUE(MethodUsesMonitor(*m));
  EXPECT_TRUE(MethodUsesOracle(*m));
  EXPECT_FALSE(MethodUsesOracle(Method::kResetOnly));
  absl::StatusOr<MethodAdapters> a = AdaptersFor("coffee_d0", *m, ids);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->task_adapter_id, "coffee_d0_noperturb");
  EXPECT_EQ(a->reset_adapter_ids, (std::map<std::string, std::string>{{"coffee_pod", "coffee_d0_reset_coffee_pod"}}));
  a = AdaptersFor("coffee_d0", Method::kOracle, ids);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->task_adapter_id, "coffee_d0");
  a = AdaptersFor("coffee_d0", *m, {"coffee_d0"});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(a.status().message().find("coffee_d0_noperturb"), std::string::npos) << a.status();
}

// A d1 task's reset skills: its own where it has them, else its d0 variant's for that object; its
// task adapters stay its own.
TEST(FarmSetupTest, AD1TaskTakesItsD0VariantsSkillForAnObjectWithoutOneOfItsOwn) {
  const std::vector<std::string> ids = {"coffee_d1", "coffee_d0", "coffee_d0_reset_coffee_pod",
                                        "coffee_d0_reset_coffee_machine_lid", "coffee_d1_reset_coffee_machine_lid"};
  absl::StatusOr<MethodAdapters> a = AdaptersFor("coffee_d1", Method::kOracle, ids);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->task_adapter_id, "coffee_d1");
  EXPECT_EQ(a->reset_adapter_ids, (std::map<std::string, std::string>{
                                      {"coffee_pod", "coffee_d0_reset_coffee_pod"},
                                      {"coffee_machine_lid", "coffee_d1_reset_coffee_machine_lid"}}));
  // A d0 task never borrows, and the d1 task adapter is never the d0 one.
  a = AdaptersFor("coffee_d0", Method::kOracle, {"coffee_d0", "coffee_d1_reset_coffee_pod"});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_TRUE(a->reset_adapter_ids.empty());
  a = AdaptersFor("coffee_d1", Method::kOracle, {"coffee_d0", "coffee_d0_reset_coffee_pod"});
  EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::orch
