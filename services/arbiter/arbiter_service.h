// flare-arbiter's gRPC front end (proto/flare/v1/arbiter.proto): converts wire types to the core's
// (core/arbiter), calls an Analyst, converts back, maps the status and counts. No decision logic here.
//
// Metrics (Prometheus, see ARCHITECTURE.md): flare_arbiter_requests_total{backend,method,outcome},
// flare_arbiter_request_seconds{backend,outcome}, flare_arbiter_parse_failures_total{backend},
// flare_arbiter_http_retries_total{backend}, flare_arbiter_monitor_streams (open streams).
// outcome is "ok", "undecided", or the status code in lower case ("unavailable", ...).
#pragma once

#include <map>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "core/arbiter/arbiter.h"
#include "flare/v1/arbiter.grpc.pb.h"
#include "services/common/metrics.h"

namespace flare::services {

// Wire <-> core conversions (INVALID_ARGUMENT for a malformed image, naming the step and camera).
absl::StatusOr<arbiter::Frame> FrameFromProto(const v1::EpisodeFrame& frame);
arbiter::TaskContext TaskContextFromProto(const v1::TaskContext& context);
void FailureAnalysisToProto(const arbiter::FailureAnalysis& analysis, v1::FailureAnalysis* out);
void VerdictToProto(const arbiter::Verdict& verdict, v1::Verdict* out);

struct ArbiterServiceOptions {
  std::string default_backend = "oracle";
  double default_period_s = 0.5;  // monitor period when the context leaves it 0
  int monitor_window_frames = 8;  // latest frames kept per stream
  double max_call_s = 300;        // cap on one backend call when the client set no deadline
};

class ArbiterServiceImpl final : public v1::ArbiterService::Service {
 public:
  // `analysts` by backend name (at least the default one); metrics are registered in `registry`,
  // which must outlive the service.
  static absl::StatusOr<std::unique_ptr<ArbiterServiceImpl>> Create(
      const ArbiterServiceOptions& options, std::shared_ptr<const arbiter::TaskCatalog> catalog,
      std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts, metrics::Registry& registry);

  grpc::Status AnalyzeEpisode(grpc::ServerContext* context, const v1::AnalyzeEpisodeRequest* request,
                              v1::FailureAnalysis* response) override;
  grpc::Status Monitor(grpc::ServerContext* context,
                       grpc::ServerReaderWriter<v1::Verdict, v1::MonitorRequest>* stream) override;

 private:
  struct Families {
    metrics::CounterFamily requests;
    metrics::HistogramFamily seconds;
    metrics::CounterFamily parse_failures;
    metrics::CounterFamily http_retries;
    metrics::Gauge streams;
  };
  ArbiterServiceImpl(const ArbiterServiceOptions& options, std::shared_ptr<const arbiter::TaskCatalog> catalog,
                     std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts, Families families);

  absl::StatusOr<arbiter::Analyst*> FindAnalyst(const std::string& name) const;
  absl::Status DoAnalyze(grpc::ServerContext* context, const v1::AnalyzeEpisodeRequest& request,
                         v1::FailureAnalysis* response);
  absl::Status DoMonitor(grpc::ServerContext* context, grpc::ServerReaderWriter<v1::Verdict, v1::MonitorRequest>* stream);
  void Record(const std::string& backend, const std::string& method, const std::string& outcome, double seconds,
              int parse_failures, int http_retries);

  ArbiterServiceOptions options_;
  std::shared_ptr<const arbiter::TaskCatalog> catalog_;
  std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts_;
  Families families_;
};

}  // namespace flare::services
