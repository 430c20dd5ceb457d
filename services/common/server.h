// What every flare service's main shares: the gRPC listening port with its credentials (plaintext,
// TLS or mTLS) and bearer-token check, the message size limit, the standard gRPC health service,
// server reflection, the Prometheus /metrics port, and a graceful shutdown on SIGTERM / SIGINT.
//
// A main parses its flags (services/common/server_flags.h), builds its service, then
//   auto signals = ShutdownSignals::Block();        // before any thread starts
//   auto server = GrpcServer::Start(options, {service.get()}, &registry);
//   signals->Wait(); (*server)->Shutdown();
//
// Token check: with options.security.auth_token set, every RPC but those of grpc.health.v1.Health
// must carry `authorization: Bearer <token>`, else it fails with UNAUTHENTICATED before reaching the
// service. gRPC runs such checks only on secure transports, so a token without TLS uses gRPC's local
// credentials, which accept loopback peers alone (plaintext on the wire, which a plain client reaches);
// Start refuses a token without TLS on a host that is not a loopback address, as the token would
// cross the network readable.
#pragma once

#include <signal.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "services/common/security.h"

namespace grpc {
class Server;
class Service;
}  // namespace grpc

namespace flare::metrics {
class Exposer;
class Registry;
}  // namespace flare::metrics

namespace flare::services {

struct ServerOptions {
  std::string name = "flare";  // the binary's name, for messages
  std::string host = "0.0.0.0";
  int port = 0;                // 0 picks a free port (see GrpcServer::port())
  int metrics_port = -1;       // -1: no /metrics; 0 picks a free port
  int64_t max_message_bytes = int64_t{16} << 20;  // largest request accepted
  double shutdown_grace_s = 5.0;                  // in-flight calls get this long at Shutdown
  ServerSecurity security;
};

// INVALID_ARGUMENT naming the field: ports outside [0, 65535] (metrics also -1), a message limit
// outside [1, INT_MAX], a negative grace, a token without TLS on a non-loopback host.
absl::Status ValidateServerOptions(const ServerOptions& options);

// Whether `host` is "localhost", "127.x.y.z" or "::1" (bracketed or not).
bool IsLoopbackHost(const std::string& host);

class GrpcServer {
 public:
  // Validates `options`, serves `registry` at /metrics (when given and metrics_port >= 0), then the
  // services (not owned; they must outlive the server) with health and reflection. UNAVAILABLE naming
  // the address when it cannot be bound.
  static absl::StatusOr<std::unique_ptr<GrpcServer>> Start(const ServerOptions& options,
                                                           const std::vector<grpc::Service*>& services,
                                                           const metrics::Registry* registry = nullptr);
  ~GrpcServer();  // Shutdown() if not done yet
  GrpcServer(const GrpcServer&) = delete;
  GrpcServer& operator=(const GrpcServer&) = delete;

  int port() const { return port_; }
  int metrics_port() const;  // -1 without /metrics
  // One line for the log, e.g. "serving gRPC on 0.0.0.0:50051 (TLS, bearer token), metrics on 0.0.0.0:9101/metrics".
  std::string Describe() const;
  // Health turns NOT_SERVING, in-flight calls get shutdown_grace_s, then the server stops. Idempotent.
  void Shutdown();

 private:
  GrpcServer() = default;
  ServerOptions options_;
  int port_ = 0;
  std::unique_ptr<metrics::Exposer> exposer_;
  std::unique_ptr<grpc::Server> server_;
  bool stopped_ = false;
};

// SIGTERM and SIGINT blocked in the calling thread; call it before any thread starts so that every
// thread inherits the mask and only Wait receives them (a signal handler may not stop a gRPC server).
class ShutdownSignals {
 public:
  static absl::StatusOr<ShutdownSignals> Block();
  // Blocks until one arrives; returns its name ("Terminated", "Interrupt").
  std::string Wait() const;

 private:
  sigset_t set_;
};

}  // namespace flare::services
