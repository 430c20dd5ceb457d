// flare-health: asks a service's standard gRPC health service (grpc.health.v1.Health/Check) whether
// it is serving. The container health checks of docker-compose.yml and deploy/k8s run it; it links
// gRPC (and services/common/security.cc for TLS) alone, so a probe every few seconds costs milliseconds.
//   flare-health --addr HOST:PORT [--service NAME] [--timeout_s 5]
//                [--tls_ca PEM [--tls_server_name NAME] [--tls_cert PEM --tls_key PEM]]
// With --tls_ca it speaks TLS to a service started with --tls_cert (and presents a client certificate
// to one with --tls_client_ca). The health service needs no bearer token.
// Exit 0: SERVING; 1: not serving or unreachable; 2: bad usage.
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <vector>

#include "services/common/security.h"

namespace {

// HealthCheckRequest { string service = 1; } by hand: this check should not need generated code.
std::string EncodeRequest(const std::string& service) {
  std::string out;
  if (service.empty()) return out;
  out.push_back(0x0a);
  size_t n = service.size();
  while (n >= 0x80) {
    out.push_back(static_cast<char>((n & 0x7f) | 0x80));
    n >>= 7;
  }
  out.push_back(static_cast<char>(n));
  return out + service;
}

// HealthCheckResponse { ServingStatus status = 1; }: -1 when malformed; absent means 0 (UNKNOWN).
int DecodeStatus(const std::string& bytes) {
  int status = 0;
  size_t i = 0;
  while (i < bytes.size()) {
    const unsigned char tag = static_cast<unsigned char>(bytes[i++]);
    if ((tag & 7) != 0) return -1;  // only varints are expected in this message
    uint64_t v = 0;
    int shift = 0;
    while (true) {
      if (i >= bytes.size() || shift > 63) return -1;
      const unsigned char b = static_cast<unsigned char>(bytes[i++]);
      v |= static_cast<uint64_t>(b & 0x7f) << shift;
      shift += 7;
      if ((b & 0x80) == 0) break;
    }
    if ((tag >> 3) == 1) status = static_cast<int>(v);
  }
  return status;
}

const char* StatusName(int s) {
  switch (s) {
    case 0: return "UNKNOWN";
    case 1: return "SERVING";
    case 2: return "NOT_SERVING";
    case 3: return "SERVICE_UNKNOWN";
    default: return "MALFORMED";
  }
}

int Usage(const std::string& message) {
  std::fprintf(stderr, "flare-health: %s\nusage: flare-health --addr HOST:PORT [--service NAME] [--timeout_s 5] "
               "[--tls_ca PEM [--tls_server_name NAME] [--tls_cert PEM --tls_key PEM]]\n",
               message.c_str());
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::map<std::string, std::string> args = {{"timeout_s", "5"}};
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const size_t eq = a.find('=');
    std::string key = a.substr(0, eq), value;
    if (key != "--addr" && key != "--service" && key != "--timeout_s" && key != "--tls_ca" && key != "--tls_cert" &&
        key != "--tls_key" && key != "--tls_server_name") {
      return Usage("unknown argument '" + a + "'");
    }
    if (eq != std::string::npos) {
      value = a.substr(eq + 1);
    } else if (i + 1 < argc) {
      value = argv[++i];
    } else {
      return Usage(key + " needs a value");
    }
    args[key.substr(2)] = value;
  }
  const std::string addr = args["addr"];
  if (addr.empty()) return Usage("--addr host:port is required");
  char* end = nullptr;
  const double timeout = std::strtod(args["timeout_s"].c_str(), &end);
  if (end == args["timeout_s"].c_str() || *end != '\0' || !(timeout > 0) || timeout > 3600) {
    return Usage("--timeout_s must be a number in (0, 3600]");
  }
  const double* timeout_s = &timeout;
  flare::services::ClientSecurityFiles files;
  files.tls_ca_file = args["tls_ca"];
  files.tls_cert_file = args["tls_cert"];
  files.tls_key_file = args["tls_key"];
  files.tls_server_name = args["tls_server_name"];
  absl::StatusOr<flare::services::ClientSecurity> security = flare::services::LoadClientSecurity(files);
  if (!security.ok()) return Usage(std::string(security.status().message()));
  auto channel = flare::services::MakeChannel(addr, *security, 1 << 20);
  grpc::GenericStub stub(channel);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(static_cast<int64_t>(*timeout_s * 1000)));
  ctx.set_wait_for_ready(true);  // a starting server is waited for, up to the deadline
  const std::string req = EncodeRequest(args["service"]);
  grpc::Slice slice(req);
  grpc::ByteBuffer request(&slice, 1), response;
  grpc::CompletionQueue cq;
  auto call = stub.PrepareUnaryCall(&ctx, "/grpc.health.v1.Health/Check", request, &cq);
  call->StartCall();
  grpc::Status status;
  call->Finish(&response, &status, reinterpret_cast<void*>(1));
  void* tag = nullptr;
  bool ok = false;
  if (!cq.Next(&tag, &ok) || !ok) {
    std::fprintf(stderr, "flare-health: %s: the call did not complete\n", addr.c_str());
    return 1;
  }
  if (status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
    std::fprintf(stderr, "flare-health: %s: no answer within %g s (unreachable, still starting%s)\n", addr.c_str(),
                 *timeout_s, security->tls ? ", or the TLS handshake fails" : "");
    return 1;
  }
  if (!status.ok()) {
    std::fprintf(stderr, "flare-health: %s: %s (gRPC code %d)\n", addr.c_str(), status.error_message().c_str(),
                 static_cast<int>(status.error_code()));
    return 1;
  }
  std::vector<grpc::Slice> slices;
  std::string bytes;
  if (response.Dump(&slices).ok()) {
    for (const grpc::Slice& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  const int serving = DecodeStatus(bytes);
  std::printf("%s %s\n", addr.c_str(), StatusName(serving));
  return serving == 1 ? 0 : 1;
}
