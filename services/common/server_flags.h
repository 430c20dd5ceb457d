// The command-line flags every flare service has, read into ServerOptions.
//
// Each service's main.cc states its own defaults once, at namespace scope:
//   FLARE_SERVER_FLAGS(/*port=*/50051, /*metrics_port=*/9101, /*max_message_bytes=*/int64_t{16} << 20);
// which defines --port, --metrics_port and --max_message_bytes; the rest (--host, --shutdown_grace_s,
// --tls_cert, --tls_key, --tls_client_ca, --auth_token_file) are defined in server_flags.cc with the
// same defaults for every service. Link flare_server_flags only into binaries that use the macro.
#pragma once

#include <cstdint>
#include <string>

#include "absl/flags/declare.h"
#include "absl/flags/flag.h"
#include "absl/status/statusor.h"
#include "services/common/server.h"

#define FLARE_SERVER_FLAGS(default_port, default_metrics_port, default_max_message_bytes)                  \
  ABSL_FLAG(int, port, default_port, "gRPC port (0 picks a free one).");                                     \
  ABSL_FLAG(int, metrics_port, default_metrics_port, "Prometheus metrics port, serving /metrics (0 picks a free one)."); \
  ABSL_FLAG(int64_t, max_message_bytes, default_max_message_bytes,                                            \
            "Largest request message accepted, in bytes; larger ones fail with RESOURCE_EXHAUSTED.")

ABSL_DECLARE_FLAG(int, port);
ABSL_DECLARE_FLAG(int, metrics_port);
ABSL_DECLARE_FLAG(int64_t, max_message_bytes);
ABSL_DECLARE_FLAG(std::string, host);
ABSL_DECLARE_FLAG(double, shutdown_grace_s);
ABSL_DECLARE_FLAG(std::string, tls_cert);
ABSL_DECLARE_FLAG(std::string, tls_key);
ABSL_DECLARE_FLAG(std::string, tls_client_ca);
ABSL_DECLARE_FLAG(std::string, auth_token_file);

namespace flare::services {

// The flags above, with the TLS files and the token loaded and everything validated (see
// LoadServerSecurity and ValidateServerOptions); `name` is the binary's, for messages.
absl::StatusOr<ServerOptions> ServerOptionsFromFlags(const std::string& name);

}  // namespace flare::services
