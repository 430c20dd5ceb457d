// flare-orchestrator's gRPC front end: evaluations and single episodes over the farm of
// core/orchestrator, with the links chosen at start (services by address, or in-process).
#pragma once

#include <grpcpp/grpcpp.h>

#include <memory>
#include <mutex>
#include <string>

#include "core/orchestrator/eval_farm.h"
#include "core/orchestrator/results_db.h"
#include "flare/v1/orchestrator.grpc.pb.h"
#include "services/orchestrator/farm_setup.h"

namespace flare::orch {

class OrchestratorServiceImpl final : public v1::OrchestratorService::Service {
 public:
  // `db` stores every episode; `setup` reaches the services; `out_dir` receives videos.
  OrchestratorServiceImpl(FarmSetup setup, std::unique_ptr<ResultsDb> db, std::string config_dir, std::string out_dir);

  grpc::Status RunEvaluation(grpc::ServerContext* context, const v1::RunEvaluationRequest* request,
                             grpc::ServerWriter<v1::EvaluationProgress>* writer) override;
  grpc::Status GetResults(grpc::ServerContext* context, const v1::GetResultsRequest* request,
                          v1::GetResultsResponse* response) override;
  grpc::Status RunEpisode(grpc::ServerContext* context, const v1::RunEpisodeRequest* request,
                          v1::EpisodeResult* response) override;

 private:
  absl::StatusOr<EvalSpec> SpecFromRequest(const v1::RunEvaluationRequest& request) const;

  FarmSetup setup_;
  std::unique_ptr<ResultsDb> db_;
  std::string config_dir_, out_dir_;
  std::mutex run_mu_;  // one evaluation at a time (they share the replicas)
};

absl::StatusOr<Method> MethodFromProto(v1::Method m);
v1::Method MethodToProto(Method m);

}  // namespace flare::orch
