// flare-policy's gRPC service in-process over a real channel: per-request adapters, streams that swap
// adapters, registry RPCs, the status code of each bad input, and the metrics it exports.
#include "services/policy/policy_service.h"

#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <cmath>

#include "tests/tools/policy_fixture.h"

namespace flare::services {
namespace {

using ::testing::HasSubstr;
using namespace flare::policy::testing;

class PolicyServiceTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string data = WriteDataset("svc_data", 10, 0.0);
    model_ = new std::string(Fresh("svc_model"));
    ASSERT_TRUE(policy::Train(SmallOptions(data, *model_, 20)).ok());
    policy::TrainOptions a = SmallOptions(data, *model_ + "/adapters/skill", 20);
    a.backbone_dir = *model_;
    a.adapter_name = "skill";
    a.rank = 2;
    a.alpha = 4;
    ASSERT_TRUE(policy::Train(a).ok());
  }

  void SetUp() override {
    auto p = policy::Policy::Load(*model_);
    ASSERT_TRUE(p.ok()) << p.status();
    policy_ = std::move(*p);
    policy::BatcherOptions bo;
    bo.max_batch = 8;
    auto s = PolicyServiceImpl::Create(policy_.get(), bo, registry_);
    ASSERT_TRUE(s.ok()) << s.status();
    service_ = std::move(*s);
    grpc::ServerBuilder b;
    b.RegisterService(service_.get());
    server_ = b.BuildAndStart();
    stub_ = v1::PolicyService::NewStub(server_->InProcessChannel({}));
  }
  void TearDown() override { server_->Shutdown(); }

  static v1::InferRequest WireRequest(const std::string& adapter, double x) {
    const policy::InferRequest core = Request(adapter, x);
    v1::InferRequest r;
    r.set_adapter_id(adapter);
    for (const auto& [k, v] : core.low_dim) {
      r.mutable_observation()->mutable_low_dim()->operator[](k).mutable_values()->Add(v.begin(), v.end());
    }
    return r;
  }

  grpc::Status CallInfer(const v1::InferRequest& r, v1::InferResponse* resp) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    return stub_->Infer(&ctx, r, resp);
  }

  static std::string* model_;
  metrics::Registry registry_;
  std::unique_ptr<policy::Policy> policy_;
  std::unique_ptr<PolicyServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<v1::PolicyService::Stub> stub_;
};
std::string* PolicyServiceTest::model_;

TEST_F(PolicyServiceTest, InferReturnsAChunkForTheNamedAdapter) {
  v1::InferResponse resp;
  ASSERT_TRUE(CallInfer(WireRequest("skill", 0.1), &resp).ok());
  EXPECT_EQ(resp.adapter_id(), "skill");
  ASSERT_EQ(resp.chunk().actions_size(), 3);
  EXPECT_EQ(resp.chunk().actions(0).values_size(), 7);
  EXPECT_GE(resp.batch_size(), 1);
  // The same request in-process gives the same chunk.
  auto direct = policy_->Infer(Request("skill", 0.1));
  ASSERT_TRUE(direct.ok());
  for (int d = 0; d < 7; ++d) EXPECT_NEAR(resp.chunk().actions(0).values(d), direct->chunk[0][d], 1e-6);
}

TEST_F(PolicyServiceTest, BadInferRequestsGetTheirCodes) {
  v1::InferResponse resp;
  EXPECT_EQ(CallInfer(WireRequest("nope", 0), &resp).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(CallInfer(WireRequest("", 0), &resp).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  v1::InferRequest missing = WireRequest("skill", 0);
  missing.mutable_observation()->mutable_low_dim()->erase("robot0_eef_quat");
  grpc::Status s = CallInfer(missing, &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("robot0_eef_quat"));
  v1::InferRequest nan = WireRequest("skill", 0);
  (*nan.mutable_observation()->mutable_low_dim())["object"].set_values(0, std::nan(""));
  EXPECT_EQ(CallInfer(nan, &resp).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  v1::InferRequest no_obs;
  no_obs.set_adapter_id("skill");
  EXPECT_EQ(CallInfer(no_obs, &resp).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

TEST_F(PolicyServiceTest, StreamSwapsAdaptersPerRequestInOrder) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  auto stream = stub_->InferStream(&ctx);
  const std::vector<std::string> order = {"skill", "skill", "base", "skill"};
  for (const auto& a : order) {
    ASSERT_TRUE(stream->Write(WireRequest(a, 0.0)));
    v1::InferResponse resp;
    ASSERT_TRUE(stream->Read(&resp));
    EXPECT_EQ(resp.adapter_id(), a);
  }
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  const std::string text = registry_.TextExposition();
  EXPECT_THAT(text, HasSubstr("flare_adapter_swaps_total 2"));
  EXPECT_THAT(text, HasSubstr("flare_policy_inference_seconds_count{adapter=\"skill\"} 3"));
  EXPECT_THAT(text, HasSubstr("flare_policy_batch_size_count"));
}

TEST_F(PolicyServiceTest, StreamEndsWithTheStatusOfABadRequest) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  auto stream = stub_->InferStream(&ctx);
  ASSERT_TRUE(stream->Write(WireRequest("missing_adapter", 0.0)));
  v1::InferResponse resp;
  EXPECT_FALSE(stream->Read(&resp));
  EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::NOT_FOUND);
}

TEST_F(PolicyServiceTest, RegistryRpcsLoadListUnloadAndRefuseTraversal) {
  grpc::ClientContext c1;
  v1::ListAdaptersResponse list;
  ASSERT_TRUE(stub_->ListAdapters(&c1, {}, &list).ok());
  ASSERT_EQ(list.adapters_size(), 1);
  EXPECT_EQ(list.adapters(0).adapter_id(), "skill");
  EXPECT_EQ(list.adapters(0).rank(), 2);

  v1::LoadAdapterRequest load;
  load.set_adapter_id("skill2");
  load.set_path("skill");
  v1::LoadAdapterResponse loaded;
  grpc::ClientContext c2;
  ASSERT_TRUE(stub_->LoadAdapter(&c2, load, &loaded).ok());
  EXPECT_EQ(loaded.adapter().adapter_id(), "skill2");
  EXPECT_GT(loaded.adapter().parameter_count(), 0);

  for (const auto& [path, code] : std::vector<std::pair<std::string, grpc::StatusCode>>{
           {"../../../etc", grpc::StatusCode::PERMISSION_DENIED},
           {"/tmp", grpc::StatusCode::PERMISSION_DENIED},
           {"", grpc::StatusCode::INVALID_ARGUMENT},
           {"absent", grpc::StatusCode::NOT_FOUND}}) {
    v1::LoadAdapterRequest bad;
    bad.set_adapter_id("evil");
    bad.set_path(path);
    grpc::ClientContext c;
    v1::LoadAdapterResponse r;
    EXPECT_EQ(stub_->LoadAdapter(&c, bad, &r).error_code(), code) << path;
  }
  grpc::ClientContext c3;
  v1::LoadAdapterResponse again;
  EXPECT_EQ(stub_->LoadAdapter(&c3, load, &again).error_code(), grpc::StatusCode::ALREADY_EXISTS);

  v1::UnloadAdapterRequest unload;
  unload.set_adapter_id("skill2");
  grpc::ClientContext c4;
  v1::UnloadAdapterResponse unloaded;
  EXPECT_TRUE(stub_->UnloadAdapter(&c4, unload, &unloaded).ok());
  grpc::ClientContext c5;
  EXPECT_EQ(stub_->UnloadAdapter(&c5, unload, &unloaded).error_code(), grpc::StatusCode::NOT_FOUND);
  grpc::ClientContext c6;
  v1::ListAdaptersResponse after;
  ASSERT_TRUE(stub_->ListAdapters(&c6, {}, &after).ok());
  EXPECT_EQ(after.adapters_size(), 1);
  const std::string text = registry_.TextExposition();
  EXPECT_THAT(text, HasSubstr("flare_policy_adapter_loads_total{outcome=\"PERMISSION_DENIED\"} 2"));
  EXPECT_THAT(text, HasSubstr("flare_policy_adapters_loaded 1"));
}

TEST_F(PolicyServiceTest, PolicyInfoDescribesTheBackbone) {
  grpc::ClientContext c;
  v1::GetPolicyInfoResponse info;
  ASSERT_TRUE(stub_->GetPolicyInfo(&c, {}, &info).ok());
  EXPECT_EQ(info.obs_mode(), "low_dim");
  EXPECT_EQ(info.chunk_size(), 3);
  EXPECT_EQ(info.max_batch(), 8);
  EXPECT_THAT(std::vector<std::string>(info.required_low_dim_keys().begin(), info.required_low_dim_keys().end()),
              ::testing::Contains("object"));
}

}  // namespace
}  // namespace flare::services
