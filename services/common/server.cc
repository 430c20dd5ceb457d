#include "services/common/server.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/auth_metadata_processor.h>
#include <pthread.h>

#include <chrono>
#include <cstring>
#include <limits>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "services/common/metrics.h"

namespace flare::services {
namespace {

constexpr absl::string_view kHealthPrefix = "/grpc.health.v1.Health/";
constexpr absl::string_view kBearer = "Bearer ";

// The token check, run by gRPC on every call before the service sees it. Health is exempt so that
// probes (flare-health, load balancers) need no secret.
class BearerTokenProcessor : public grpc::AuthMetadataProcessor {
 public:
  BearerTokenProcessor(std::string name, std::string token) : name_(std::move(name)), token_(std::move(token)) {}
  bool IsBlocking() const override { return false; }  // a comparison: no need for a thread of its own

  grpc::Status Process(const InputMetadata& metadata, grpc::AuthContext*, OutputMetadata* consumed,
                       OutputMetadata*) override {
    absl::string_view path;
    if (auto it = metadata.find(":path"); it != metadata.end()) path = absl::string_view(it->second.data(), it->second.size());
    if (absl::StartsWith(path, kHealthPrefix)) return grpc::Status::OK;
    auto it = metadata.find("authorization");
    if (it == metadata.end()) {
      return Refuse(path, "carries no 'authorization: Bearer <token>' metadata");
    }
    const absl::string_view value(it->second.data(), it->second.size());
    if (!absl::StartsWith(value, kBearer)) return Refuse(path, "has 'authorization' metadata that is not 'Bearer <token>'");
    if (!ConstantTimeEquals(token_, value.substr(kBearer.size()))) return Refuse(path, "has a wrong bearer token");
    // The service never sees the token.
    consumed->emplace(std::string(it->first.data(), it->first.size()), std::string(value));
    return grpc::Status::OK;
  }

 private:
  grpc::Status Refuse(absl::string_view path, absl::string_view why) const {
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        absl::StrCat(name_, ": call ", path.empty() ? "(no method)" : path, " ", why));
  }
  const std::string name_;
  const std::string token_;
};

std::shared_ptr<grpc::ServerCredentials> MakeServerCredentials(const ServerOptions& o) {
  const ServerSecurity& s = o.security;
  std::shared_ptr<grpc::ServerCredentials> creds;
  if (s.tls()) {
    grpc::SslServerCredentialsOptions ssl(s.client_ca_pem.empty()
                                              ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                              : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
    ssl.pem_root_certs = s.client_ca_pem;
    ssl.pem_key_cert_pairs.push_back({s.private_key_pem, s.cert_chain_pem});
    creds = grpc::SslServerCredentials(ssl);
  } else if (!s.auth_token.empty()) {
    // gRPC runs an AuthMetadataProcessor only on secure transports; local credentials are one
    // (loopback peers only, no encryption), which plaintext clients reach unchanged.
    creds = grpc::experimental::LocalServerCredentials(LOCAL_TCP);
  } else {
    return grpc::InsecureServerCredentials();
  }
  if (!s.auth_token.empty()) creds->SetAuthMetadataProcessor(std::make_shared<BearerTokenProcessor>(o.name, s.auth_token));
  return creds;
}

bool ValidPort(int port) { return port >= 0 && port <= 65535; }

}  // namespace

bool IsLoopbackHost(const std::string& host) {
  absl::string_view h = host;
  if (absl::ConsumePrefix(&h, "[")) {
    if (!absl::ConsumeSuffix(&h, "]")) return false;
  }
  if (h == "localhost" || h == "::1") return true;
  std::vector<absl::string_view> octets = absl::StrSplit(h, '.');
  if (octets.size() != 4 || octets[0] != "127") return false;
  for (absl::string_view o : octets) {
    int v = 0;
    if (!absl::SimpleAtoi(o, &v) || v < 0 || v > 255) return false;
  }
  return true;
}

absl::Status ValidateServerOptions(const ServerOptions& o) {
  if (!ValidPort(o.port)) return absl::InvalidArgumentError(absl::StrCat("--port=", o.port, " is not a TCP port"));
  if (o.metrics_port != -1 && !ValidPort(o.metrics_port)) {
    return absl::InvalidArgumentError(absl::StrCat("--metrics_port=", o.metrics_port, " is not a TCP port"));
  }
  if (o.max_message_bytes < 1 || o.max_message_bytes > std::numeric_limits<int>::max()) {
    return absl::InvalidArgumentError(absl::StrCat("--max_message_bytes=", o.max_message_bytes, " is outside [1, ",
                                                   std::numeric_limits<int>::max(), "]"));
  }
  if (!(o.shutdown_grace_s >= 0)) {
    return absl::InvalidArgumentError(absl::StrCat("--shutdown_grace_s=", o.shutdown_grace_s, " is negative"));
  }
  if (!o.security.auth_token.empty() && !o.security.tls() && !IsLoopbackHost(o.host)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "a bearer token without TLS needs a loopback --host (127.0.0.1, ::1 or localhost), not --host=", o.host,
        ": in plaintext the token would cross the network readable; add --tls_cert and --tls_key"));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<GrpcServer>> GrpcServer::Start(const ServerOptions& options,
                                                              const std::vector<grpc::Service*>& services,
                                                              const metrics::Registry* registry) {
  if (absl::Status s = ValidateServerOptions(options); !s.ok()) return s;
  std::unique_ptr<GrpcServer> out(new GrpcServer());
  out->options_ = options;
  if (registry != nullptr && options.metrics_port >= 0) {
    absl::StatusOr<std::unique_ptr<metrics::Exposer>> exposer =
        metrics::Exposer::Start(absl::StrCat(options.host, ":", options.metrics_port));
    if (!exposer.ok()) return exposer.status();
    out->exposer_ = *std::move(exposer);
    out->exposer_->Serve(*registry);
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  const std::string address = absl::StrCat(options.host, ":", options.port);
  builder.AddListeningPort(address, MakeServerCredentials(options), &out->port_);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);  // a port in use is an error, not shared
  for (grpc::Service* s : services) builder.RegisterService(s);
  out->server_ = builder.BuildAndStart();
  if (out->server_ == nullptr || out->port_ == 0) {
    out->server_.reset();
    out->stopped_ = true;
    return absl::UnavailableError(absl::StrCat("cannot serve gRPC on ", address));
  }
  return out;
}

GrpcServer::~GrpcServer() { Shutdown(); }

int GrpcServer::metrics_port() const { return exposer_ == nullptr ? -1 : exposer_->port(); }

std::string GrpcServer::Describe() const {
  std::string out = absl::StrCat("serving gRPC on ", options_.host, ":", port_, " (", options_.security.Describe(), ")");
  if (exposer_ != nullptr) absl::StrAppend(&out, ", metrics on ", options_.host, ":", exposer_->port(), "/metrics");
  return out;
}

void GrpcServer::Shutdown() {
  if (stopped_) return;
  stopped_ = true;
  server_->GetHealthCheckService()->Shutdown();  // NOT_SERVING while draining
  server_->Shutdown(std::chrono::system_clock::now() +
                    std::chrono::microseconds(static_cast<int64_t>(options_.shutdown_grace_s * 1e6)));
  server_->Wait();
}

absl::StatusOr<ShutdownSignals> ShutdownSignals::Block() {
  ShutdownSignals s;
  sigemptyset(&s.set_);
  sigaddset(&s.set_, SIGTERM);
  sigaddset(&s.set_, SIGINT);
  if (pthread_sigmask(SIG_BLOCK, &s.set_, nullptr) != 0) return absl::InternalError("cannot block SIGTERM/SIGINT");
  return s;
}

std::string ShutdownSignals::Wait() const {
  int signal_number = 0;
  sigwait(&set_, &signal_number);
  return strsignal(signal_number);
}

}  // namespace flare::services
