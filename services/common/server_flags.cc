#include "services/common/server_flags.h"

ABSL_FLAG(std::string, host, "0.0.0.0", "Address to bind the gRPC and metrics ports to.");
ABSL_FLAG(double, shutdown_grace_s, 5.0, "On SIGTERM/SIGINT, seconds in-flight calls get before cancellation.");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain: serve gRPC over TLS (with --tls_key).");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert.");
ABSL_FLAG(std::string, tls_client_ca, "",
          "PEM roots: require client certificates signed by them (mTLS); needs --tls_cert.");
ABSL_FLAG(std::string, auth_token_file, "",
          "File holding the bearer token every RPC but health must carry ('authorization: Bearer <token>'); "
          "empty: $FLARE_AUTH_TOKEN, else no token check. Without TLS, only with a loopback --host.");

namespace flare::services {

absl::StatusOr<ServerOptions> ServerOptionsFromFlags(const std::string& name) {
  ServerOptions o;
  o.name = name;
  o.host = absl::GetFlag(FLAGS_host);
  o.port = absl::GetFlag(FLAGS_port);
  o.metrics_port = absl::GetFlag(FLAGS_metrics_port);
  o.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  o.shutdown_grace_s = absl::GetFlag(FLAGS_shutdown_grace_s);
  ServerSecurityFiles files;
  files.tls_cert_file = absl::GetFlag(FLAGS_tls_cert);
  files.tls_key_file = absl::GetFlag(FLAGS_tls_key);
  files.tls_client_ca_file = absl::GetFlag(FLAGS_tls_client_ca);
  files.auth_token_file = absl::GetFlag(FLAGS_auth_token_file);
  absl::StatusOr<ServerSecurity> security = LoadServerSecurity(files);
  if (!security.ok()) return security.status();
  o.security = *std::move(security);
  if (absl::Status s = ValidateServerOptions(o); !s.ok()) return s;
  return o;
}

}  // namespace flare::services
