// flare-policy's gRPC front end (proto/flare/v1/policy.proto): converts wire types to the core's
// (core/policy), calls Policy through a Batcher that merges concurrent requests of all sessions and
// adapters into one forward pass, converts back and maps the status. No model logic here.
#pragma once

#include <map>
#include <memory>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "core/policy/batcher.h"
#include "core/policy/policy.h"
#include "flare/v1/policy.grpc.pb.h"
#include "services/common/metrics.h"

namespace flare::services {

class PolicyServiceImpl final : public flare::v1::PolicyService::Service {
 public:
  // `policy` and `registry` must outlive the service.
  static absl::StatusOr<std::unique_ptr<PolicyServiceImpl>> Create(policy::Policy* policy,
                                                                   const policy::BatcherOptions& batching,
                                                                   metrics::Registry& registry);
  ~PolicyServiceImpl() override;

  grpc::Status Infer(grpc::ServerContext* context, const v1::InferRequest* request,
                     v1::InferResponse* response) override;
  grpc::Status InferStream(grpc::ServerContext* context,
                           grpc::ServerReaderWriter<v1::InferResponse, v1::InferRequest>* stream) override;
  grpc::Status LoadAdapter(grpc::ServerContext* context, const v1::LoadAdapterRequest* request,
                           v1::LoadAdapterResponse* response) override;
  grpc::Status UnloadAdapter(grpc::ServerContext* context, const v1::UnloadAdapterRequest* request,
                             v1::UnloadAdapterResponse* response) override;
  grpc::Status ListAdapters(grpc::ServerContext* context, const v1::ListAdaptersRequest* request,
                            v1::ListAdaptersResponse* response) override;
  grpc::Status GetPolicyInfo(grpc::ServerContext* context, const v1::GetPolicyInfoRequest* request,
                             v1::GetPolicyInfoResponse* response) override;

 private:
  PolicyServiceImpl(policy::Policy* policy, const policy::BatcherOptions& batching);
  absl::Status DoInfer(const v1::InferRequest& request, v1::InferResponse* response);
  void CountRequest(const std::string& method, const absl::Status& status);
  void ObserveLatency(const std::string& adapter_id, double seconds);
  void RefreshAdapterGauge();

  policy::Policy* policy_;
  policy::BatcherOptions batching_;
  std::unique_ptr<policy::Batcher> batcher_;
  std::optional<metrics::HistogramFamily> latency_family_;
  std::optional<metrics::CounterFamily> requests_family_;
  std::optional<metrics::CounterFamily> loads_family_;
  metrics::Histogram batch_size_;
  metrics::Counter swaps_;
  metrics::Gauge adapters_loaded_;
  absl::Mutex mu_;
  std::map<std::string, metrics::Histogram> latency_by_adapter_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, metrics::Counter> requests_by_outcome_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, metrics::Counter> loads_by_outcome_ ABSL_GUARDED_BY(mu_);
};

}  // namespace flare::services
