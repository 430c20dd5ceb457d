// Transport security of the services and of the clients inside the project: optional TLS (with
// optional client certificates, mTLS) and an optional bearer token.
//
// Files are read and checked once, at start-up, into plain strings here; gRPC credentials are made
// from them in server.cc (servers) and MakeChannel (clients). gRPC headers stay out of this header.
//
// The token comes from a file (--auth_token_file) or, when no file is named, from the environment
// variable FLARE_AUTH_TOKEN. Surrounding whitespace (a trailing newline) is not part of it. With a
// token, a service answers every RPC except the standard gRPC health service with UNAUTHENTICATED
// unless it carries the metadata `authorization: Bearer <token>`.
#pragma once

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace grpc {
class Channel;
}  // namespace grpc

namespace flare::services {

// The environment variable read when no token file is named.
inline constexpr char kAuthTokenEnv[] = "FLARE_AUTH_TOKEN";

// A server's security settings as given (paths; empty means unset).
struct ServerSecurityFiles {
  std::string tls_cert_file;       // PEM certificate chain; with tls_key_file, or neither
  std::string tls_key_file;        // PEM private key of the certificate
  std::string tls_client_ca_file;  // PEM roots: clients must present a certificate they sign (mTLS); needs TLS
  std::string auth_token_file;     // bearer token; empty: $FLARE_AUTH_TOKEN, if set
};

// A server's security settings, loaded and checked.
struct ServerSecurity {
  std::string cert_chain_pem;   // empty: plaintext
  std::string private_key_pem;
  std::string client_ca_pem;    // non-empty: client certificates required and verified
  std::string auth_token;       // empty: no token check
  bool tls() const { return !cert_chain_pem.empty(); }
  // "plaintext", "TLS", "mTLS", each followed by ", bearer token" when a token is checked.
  std::string Describe() const;
};

// INVALID_ARGUMENT when only one of cert and key is given, or a client CA without them; NOT_FOUND /
// PERMISSION_DENIED naming a file that cannot be read; INVALID_ARGUMENT naming a file that is empty,
// is not PEM of the right kind, or a key that does not match the certificate.
absl::StatusOr<ServerSecurity> LoadServerSecurity(const ServerSecurityFiles& files);

// A client's security settings as given. TLS is on when `tls` is set or any tls_* file is named.
struct ClientSecurityFiles {
  bool tls = false;
  std::string tls_ca_file;      // PEM roots that sign the servers' certificates; empty: the system's roots
  std::string tls_cert_file;    // client certificate for servers that require one (mTLS); with tls_key_file
  std::string tls_key_file;
  std::string tls_server_name;  // name checked against the servers' certificates instead of the address host
  std::string auth_token_file;  // bearer token sent on every call; empty: $FLARE_AUTH_TOKEN, if set
};

struct ClientSecurity {
  bool tls = false;
  std::string root_certs_pem;  // empty with tls: the system's roots
  std::string cert_chain_pem;
  std::string private_key_pem;
  std::string server_name;
  std::string auth_token;      // empty: none sent
};

// The same checks as LoadServerSecurity, for the client's files.
absl::StatusOr<ClientSecurity> LoadClientSecurity(const ClientSecurityFiles& files);

// The bearer token from `file`, else (file empty) from $FLARE_AUTH_TOKEN; "" when neither is set.
// An unreadable file, or a file or variable holding only whitespace, is an error naming it.
absl::StatusOr<std::string> LoadAuthToken(const std::string& file);

// Whether `presented` equals `secret`, in time that depends on the secret's length only.
bool ConstantTimeEquals(absl::string_view secret, absl::string_view presented);

// A channel to `address` (host:port) with `security`: TLS or plaintext, the bearer token added to
// the metadata of every call, and messages up to `max_receive_message_bytes` accepted. Connects
// lazily, like grpc::CreateChannel.
std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ClientSecurity& security,
                                           int max_receive_message_bytes = 64 << 20);

}  // namespace flare::services
