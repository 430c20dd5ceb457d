// flare-sim's gRPC front end: converts the wire types of proto/flare/v1/sim.proto to the core's
// (core/sim), calls flare::sim::Env, converts back and maps the status. No simulation logic here.
//
// Concurrency: one process holds many sessions. The session map has its own lock, held only to find,
// add or remove a session; each session's Env has another, held for the whole of one call on it, so
// calls on one session are serialised and calls on different sessions run in parallel.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/random/random.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "core/sim/task_spec.h"
#include "flare/v1/sim.grpc.pb.h"
#include "services/common/metrics.h"

namespace flare::services {

struct SimServiceOptions {
  // Task config directory; empty means sim::DefaultTaskConfigDir().
  std::string config_dir;
  // CreateSession answers RESOURCE_EXHAUSTED beyond this many open sessions.
  int max_sessions = 64;
};

// Observation and Render image sizes accepted from clients, per side.
inline constexpr int kMinImageSide_px = 1;
inline constexpr int kMaxImageSide_px = 1024;
inline constexpr int kDefaultImageSide_px = 84;

class SimServiceImpl final : public flare::v1::SimService::Service {
 public:
  // Loads and validates every task config once, at start-up (a broken file stops the server with a
  // message naming it), and registers the service's metrics in `registry`, which must outlive it.
  static absl::StatusOr<std::unique_ptr<SimServiceImpl>> Create(const SimServiceOptions& options,
                                                                metrics::Registry& registry);
  ~SimServiceImpl() override;

  grpc::Status ListTasks(grpc::ServerContext* context, const v1::ListTasksRequest* request,
                         v1::ListTasksResponse* response) override;
  grpc::Status CreateSession(grpc::ServerContext* context, const v1::CreateSessionRequest* request,
                             v1::CreateSessionResponse* response) override;
  grpc::Status Reset(grpc::ServerContext* context, const v1::ResetRequest* request,
                     v1::ResetResponse* response) override;
  grpc::Status Step(grpc::ServerContext* context,
                    grpc::ServerReaderWriter<v1::StepResponse, v1::StepRequest>* stream) override;
  grpc::Status GetState(grpc::ServerContext* context, const v1::GetStateRequest* request,
                        v1::GetStateResponse* response) override;
  grpc::Status SetState(grpc::ServerContext* context, const v1::SetStateRequest* request,
                        v1::SetStateResponse* response) override;
  grpc::Status InjectFault(grpc::ServerContext* context, const v1::InjectFaultRequest* request,
                           v1::InjectFaultResponse* response) override;
  grpc::Status Render(grpc::ServerContext* context, const v1::RenderRequest* request,
                      v1::RenderResponse* response) override;
  grpc::Status GetPrivilegedState(grpc::ServerContext* context, const v1::GetPrivilegedStateRequest* request,
                                  v1::GetPrivilegedStateResponse* response) override;
  grpc::Status CloseSession(grpc::ServerContext* context, const v1::CloseSessionRequest* request,
                            v1::CloseSessionResponse* response) override;

  int active_sessions() const;

 private:
  struct Session;
  struct TaskMetrics {
    metrics::Counter steps;
    metrics::Histogram step_seconds;
  };

  SimServiceImpl(const SimServiceOptions& options, std::map<std::string, sim::TaskSpec> specs);

  // Each RPC's body, in core terms; the overrides above only map the returned status.
  absl::Status DoCreateSession(const v1::CreateSessionRequest& request, v1::CreateSessionResponse* response);
  absl::Status DoReset(const v1::ResetRequest& request, v1::ResetResponse* response);
  absl::Status DoStep(const v1::StepRequest& request, v1::StepResponse* response);
  absl::Status DoGetState(const v1::GetStateRequest& request, v1::GetStateResponse* response);
  absl::Status DoSetState(const v1::SetStateRequest& request, v1::SetStateResponse* response);
  absl::Status DoInjectFault(const v1::InjectFaultRequest& request, v1::InjectFaultResponse* response);
  absl::Status DoRender(const v1::RenderRequest& request, v1::RenderResponse* response);
  absl::Status DoGetPrivilegedState(const v1::GetPrivilegedStateRequest& request,
                                    v1::GetPrivilegedStateResponse* response);
  absl::Status DoCloseSession(const v1::CloseSessionRequest& request);

  // Runs `fn(Session&)` with the session's lock held; NOT_FOUND for an unknown or closed session.
  template <typename Fn>
  absl::Status WithSession(const std::string& session_id, Fn&& fn);

  const SimServiceOptions options_;
  const std::map<std::string, sim::TaskSpec> specs_;  // by task id; immutable after Create

  // Metrics handles, immutable after Create.
  metrics::Gauge active_sessions_;
  metrics::Histogram render_seconds_;
  std::map<std::string, TaskMetrics> task_metrics_;  // by task id

  mutable absl::Mutex sessions_mu_;
  std::map<std::string, std::shared_ptr<Session>> sessions_ ABSL_GUARDED_BY(sessions_mu_);
  // Sessions being built outside the lock (building a model is slow) still count against the limit.
  int pending_sessions_ ABSL_GUARDED_BY(sessions_mu_) = 0;
  // Session ids are random so that an id from before a restart never names a new session.
  absl::BitGen id_bitgen_ ABSL_GUARDED_BY(sessions_mu_);
};

}  // namespace flare::services
