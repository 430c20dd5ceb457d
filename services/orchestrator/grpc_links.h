// The orchestrator's gRPC clients: SimLink over flare-sim (a session and its Step stream),
// PolicyLink over flare-policy (an InferStream per episode) and MonitorLink over flare-arbiter (a
// Monitor stream per episode). Every unary call has a deadline; streams have an episode deadline
// and are cancelled when the episode ends.
#pragma once

#include <memory>
#include <string>

#include "core/orchestrator/links.h"
#include "services/common/security.h"

namespace flare::orch {

struct GrpcLinkOptions {
  double unary_deadline_s = 10.0;
  double create_session_deadline_s = 120.0;  // builds and compiles the task's model on the server
  double stream_deadline_s = 3600.0;  // one episode's streams
  double connect_timeout_s = 5.0;     // waiting for a channel at creation
  int image_px = 84;               // the monitor's frames
  int observation_image_px = 0;    // > 0: observations carry the cameras at this size (an rgb policy)
  services::ClientSecurity security;  // TLS and bearer token of every channel (default: plaintext, none)
};

// UNAVAILABLE naming the address when the service cannot be reached within connect_timeout_s (with
// TLS this includes a failed handshake: an untrusted certificate or a name it does not carry).
absl::StatusOr<std::unique_ptr<SimLink>> ConnectSim(const std::string& address, const GrpcLinkOptions& options = {});
absl::StatusOr<std::unique_ptr<PolicyLink>> ConnectPolicy(const std::string& address,
                                                          const GrpcLinkOptions& options = {});
// `backend` empty: the arbiter's default. `monitor_period_s` is the simulated time between frames.
absl::StatusOr<std::unique_ptr<MonitorLink>> ConnectMonitor(const std::string& address, const std::string& backend,
                                                            const GrpcLinkOptions& options = {});

// NOT_FOUND when flare-policy at `address` has no adapter `adapter_id` loaded.
absl::Status CheckAdapterLoaded(const std::string& address, const std::string& adapter_id,
                                const GrpcLinkOptions& options = {});

}  // namespace flare::orch
