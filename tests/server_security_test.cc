// The shared server set-up (services/common/server.h) and the clients' channels (security.h) over
// real gRPC on loopback: the bearer-token check, TLS and mTLS, the message size limit, and the
// refusals at start-up. Certificates are made by openssl in a fresh temporary directory per test.
#include "services/common/server.h"

#include <gmock/gmock.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <stdlib.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>

#include "absl/strings/str_cat.h"
#include "flare/v1/policy.grpc.pb.h"
#include "services/common/security.h"

namespace flare::services {
namespace {

using ::testing::HasSubstr;

// A fresh directory, removed at the end of the test.
class TempDir {
 public:
  TempDir() {
    std::string tmpl = (std::filesystem::temp_directory_path() / "flare_security_XXXXXX").string();
    path_ = mkdtemp(tmpl.data());
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  std::string File(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

void Write(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }

std::string Read(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// A self-signed certificate for 127.0.0.1 and localhost: <dir>/<name>.crt and <name>.key.
void MakeCertificate(const TempDir& dir, const std::string& name) {
  const std::string cmd = absl::StrCat(
      "openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 1 -subj /CN=", name,
      " -addext subjectAltName=DNS:localhost,IP:127.0.0.1 -keyout ", dir.File(name + ".key"), " -out ",
      dir.File(name + ".crt"), " >/dev/null 2>&1");
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

// A PolicyService whose ListAdapters answers one adapter and notes whether the call carried
// an authorization header (the token check should consume it).
class FakePolicy final : public v1::PolicyService::Service {
 public:
  grpc::Status ListAdapters(grpc::ServerContext* ctx, const v1::ListAdaptersRequest*,
                            v1::ListAdaptersResponse* resp) override {
    saw_authorization = ctx->client_metadata().count("authorization") > 0;
    resp->add_adapters()->set_adapter_id("stack_d0_retry");
    return grpc::Status::OK;
  }
  std::atomic<bool> saw_authorization{false};
};

struct Fixture {
  FakePolicy service;
  std::unique_ptr<GrpcServer> server;
  std::string address;  // 127.0.0.1:<port>
};

// Starts a server on 127.0.0.1 with `security`; the test fails when it cannot start.
std::unique_ptr<Fixture> Serve(const ServerSecurity& security, int64_t max_message_bytes = 1 << 20) {
  auto f = std::make_unique<Fixture>();
  ServerOptions o;
  o.name = "flare-test";
  o.host = "127.0.0.1";
  o.port = 0;
  o.max_message_bytes = max_message_bytes;
  o.shutdown_grace_s = 0;
  o.security = security;
  absl::StatusOr<std::unique_ptr<GrpcServer>> s = GrpcServer::Start(o, {&f->service});
  EXPECT_TRUE(s.ok()) << s.status();
  if (!s.ok()) return nullptr;
  f->server = *std::move(s);
  f->address = absl::StrCat("127.0.0.1:", f->server->port());
  return f;
}

grpc::Status ListAdapters(const std::string& address, const ClientSecurity& security,
                          v1::ListAdaptersResponse* resp = nullptr) {
  auto stub = v1::PolicyService::NewStub(MakeChannel(address, security));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  v1::ListAdaptersResponse local;
  return stub->ListAdapters(&ctx, v1::ListAdaptersRequest(), resp ? resp : &local);
}

// grpc.health.v1.Health/Check for the whole server, by hand (no generated health code here).
grpc::Status HealthCheck(const std::string& address, const ClientSecurity& security, std::string* response_bytes) {
  grpc::GenericStub stub(MakeChannel(address, security));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  grpc::ByteBuffer request, response;
  grpc::Slice empty(std::string{});
  request = grpc::ByteBuffer(&empty, 1);
  std::promise<grpc::Status> done;
  stub.UnaryCall(&ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &response,
                 [&](grpc::Status s) { done.set_value(s); });
  grpc::Status status = done.get_future().get();
  std::vector<grpc::Slice> slices;
  if (status.ok() && response.Dump(&slices).ok()) {
    for (const grpc::Slice& s : slices) response_bytes->append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  return status;
}

ServerSecurity TokenOnly(const std::string& token) {
  ServerSecurity s;
  s.auth_token = token;
  return s;
}

ClientSecurity WithToken(const std::string& token) {
  ClientSecurity c;
  c.auth_token = token;
  return c;
}

// ---- the bearer token (plaintext on loopback) ----

TEST(BearerToken, CallWithoutTokenIsUnauthenticated) {
  auto f = Serve(TokenOnly("s3cret"));
  ASSERT_NE(f, nullptr);
  grpc::Status s = ListAdapters(f->address, ClientSecurity());
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(s.error_message(),
            "flare-test: call /flare.v1.PolicyService/ListAdapters carries no 'authorization: Bearer <token>' metadata");
}

TEST(BearerToken, CallWithWrongTokenIsUnauthenticated) {
  auto f = Serve(TokenOnly("s3cret"));
  ASSERT_NE(f, nullptr);
  grpc::Status s = ListAdapters(f->address, WithToken("s3cres"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_THAT(s.error_message(), HasSubstr("has a wrong bearer token"));
  // A prefix of the right token is wrong too.
  EXPECT_EQ(ListAdapters(f->address, WithToken("s3cre")).error_code(), grpc::StatusCode::UNAUTHENTICATED);
}

TEST(BearerToken, AuthorizationThatIsNotBearerIsUnauthenticated) {
  auto f = Serve(TokenOnly("s3cret"));
  ASSERT_NE(f, nullptr);
  auto stub = v1::PolicyService::NewStub(MakeChannel(f->address, ClientSecurity()));
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Basic s3cret");
  v1::ListAdaptersResponse resp;
  grpc::Status s = stub->ListAdapters(&ctx, v1::ListAdaptersRequest(), &resp);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_THAT(s.error_message(), HasSubstr("is not 'Bearer <token>'"));
}

TEST(BearerToken, CallWithRightTokenIsServedAndTheServiceNeverSeesTheToken) {
  auto f = Serve(TokenOnly("s3cret"));
  ASSERT_NE(f, nullptr);
  v1::ListAdaptersResponse resp;
  grpc::Status s = ListAdapters(f->address, WithToken("s3cret"), &resp);
  ASSERT_TRUE(s.ok()) << s.error_message();
  ASSERT_EQ(resp.adapters_size(), 1);
  EXPECT_EQ(resp.adapters(0).adapter_id(), "stack_d0_retry");
  EXPECT_FALSE(f->service.saw_authorization);
}

TEST(BearerToken, HealthNeedsNoToken) {
  auto f = Serve(TokenOnly("s3cret"));
  ASSERT_NE(f, nullptr);
  std::string bytes;
  grpc::Status s = HealthCheck(f->address, ClientSecurity(), &bytes);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_EQ(bytes, std::string("\x08\x01", 2));  // status: SERVING
}

TEST(BearerToken, WithoutATokenEveryCallIsServed) {
  auto f = Serve(ServerSecurity());
  ASSERT_NE(f, nullptr);
  EXPECT_TRUE(ListAdapters(f->address, ClientSecurity()).ok());
  EXPECT_TRUE(ListAdapters(f->address, WithToken("anything")).ok());
}

TEST(BearerToken, ConstantTimeEqualsComparesWholeStrings) {
  EXPECT_TRUE(ConstantTimeEquals("s3cret", "s3cret"));
  EXPECT_FALSE(ConstantTimeEquals("s3cret", "s3cre"));
  EXPECT_FALSE(ConstantTimeEquals("s3cret", "s3cret!"));
  EXPECT_FALSE(ConstantTimeEquals("s3cret", "S3cret"));
  EXPECT_FALSE(ConstantTimeEquals("s3cret", ""));
}

// ---- TLS and mTLS ----

TEST(Tls, TlsClientReachesTlsServerWithTheToken) {
  TempDir dir;
  MakeCertificate(dir, "server");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("server.crt");
  files.tls_key_file = dir.File("server.key");
  absl::StatusOr<ServerSecurity> security = LoadServerSecurity(files);
  ASSERT_TRUE(security.ok()) << security.status();
  security->auth_token = "s3cret";
  EXPECT_EQ(security->Describe(), "TLS, bearer token");
  auto f = Serve(*security);
  ASSERT_NE(f, nullptr);

  ClientSecurityFiles cf;
  cf.tls_ca_file = dir.File("server.crt");
  absl::StatusOr<ClientSecurity> client = LoadClientSecurity(cf);
  ASSERT_TRUE(client.ok()) << client.status();
  ASSERT_TRUE(client->tls);
  EXPECT_EQ(ListAdapters(f->address, *client).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  client->auth_token = "s3cret";
  grpc::Status s = ListAdapters(f->address, *client);
  EXPECT_TRUE(s.ok()) << s.error_message();
  std::string bytes;
  client->auth_token.clear();
  EXPECT_TRUE(HealthCheck(f->address, *client, &bytes).ok());
}

TEST(Tls, PlaintextClientAgainstTlsServerIsUnavailable) {
  TempDir dir;
  MakeCertificate(dir, "server");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("server.crt");
  files.tls_key_file = dir.File("server.key");
  absl::StatusOr<ServerSecurity> security = LoadServerSecurity(files);
  ASSERT_TRUE(security.ok()) << security.status();
  auto f = Serve(*security);
  ASSERT_NE(f, nullptr);
  EXPECT_EQ(ListAdapters(f->address, ClientSecurity()).error_code(), grpc::StatusCode::UNAVAILABLE);
}

TEST(Tls, ClientThatTrustsAnotherCertificateIsUnavailable) {
  TempDir dir;
  MakeCertificate(dir, "server");
  MakeCertificate(dir, "other");
  ServerSecurity security;
  security.cert_chain_pem = Read(dir.File("server.crt"));
  security.private_key_pem = Read(dir.File("server.key"));
  auto f = Serve(security);
  ASSERT_NE(f, nullptr);
  ClientSecurity client;
  client.tls = true;
  client.root_certs_pem = Read(dir.File("other.crt"));
  EXPECT_EQ(ListAdapters(f->address, client).error_code(), grpc::StatusCode::UNAVAILABLE);
}

TEST(Tls, ServerNameOverrideIsCheckedAgainstTheCertificate) {
  TempDir dir;
  MakeCertificate(dir, "server");
  ServerSecurity security;
  security.cert_chain_pem = Read(dir.File("server.crt"));
  security.private_key_pem = Read(dir.File("server.key"));
  auto f = Serve(security);
  ASSERT_NE(f, nullptr);
  ClientSecurity client;
  client.tls = true;
  client.root_certs_pem = security.cert_chain_pem;
  client.server_name = "localhost";  // in the certificate
  EXPECT_TRUE(ListAdapters(f->address, client).ok());
  client.server_name = "flare-elsewhere";  // not in it
  EXPECT_EQ(ListAdapters(f->address, client).error_code(), grpc::StatusCode::UNAVAILABLE);
}

TEST(Tls, MutualTlsRefusesClientsWithoutACertificate) {
  TempDir dir;
  MakeCertificate(dir, "server");
  MakeCertificate(dir, "client");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("server.crt");
  files.tls_key_file = dir.File("server.key");
  files.tls_client_ca_file = dir.File("client.crt");
  absl::StatusOr<ServerSecurity> security = LoadServerSecurity(files);
  ASSERT_TRUE(security.ok()) << security.status();
  EXPECT_EQ(security->Describe(), "mTLS");
  auto f = Serve(*security);
  ASSERT_NE(f, nullptr);

  ClientSecurityFiles cf;
  cf.tls_ca_file = dir.File("server.crt");
  absl::StatusOr<ClientSecurity> anonymous = LoadClientSecurity(cf);
  ASSERT_TRUE(anonymous.ok()) << anonymous.status();
  EXPECT_EQ(ListAdapters(f->address, *anonymous).error_code(), grpc::StatusCode::UNAVAILABLE);
  cf.tls_cert_file = dir.File("client.crt");
  cf.tls_key_file = dir.File("client.key");
  absl::StatusOr<ClientSecurity> known = LoadClientSecurity(cf);
  ASSERT_TRUE(known.ok()) << known.status();
  grpc::Status s = ListAdapters(f->address, *known);
  EXPECT_TRUE(s.ok()) << s.error_message();
}

// ---- message size ----

TEST(Limits, RequestOverTheMessageLimitIsResourceExhausted) {
  auto f = Serve(ServerSecurity(), /*max_message_bytes=*/1024);
  ASSERT_NE(f, nullptr);
  auto stub = v1::PolicyService::NewStub(MakeChannel(f->address, ClientSecurity()));
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  v1::LoadAdapterRequest req;
  req.set_path(std::string(4096, 'x'));
  v1::LoadAdapterResponse resp;
  EXPECT_EQ(stub->LoadAdapter(&ctx, req, &resp).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
}

// ---- refusals at start-up ----

TEST(StartUp, MissingCertificateFileIsNotFoundNamingIt) {
  TempDir dir;
  MakeCertificate(dir, "server");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("missing.crt");
  files.tls_key_file = dir.File("server.key");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.status().message(), HasSubstr(absl::StrCat("--tls_cert file ", dir.File("missing.crt"), " cannot be read")));
}

TEST(StartUp, CertificateWithoutKeyIsInvalidArgument) {
  TempDir dir;
  MakeCertificate(dir, "server");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("server.crt");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("give both or neither (got only --tls_cert)"));
}

TEST(StartUp, FileThatIsNotACertificateIsInvalidArgumentNamingIt) {
  TempDir dir;
  MakeCertificate(dir, "server");
  Write(dir.File("junk.crt"), "not a certificate\n");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("junk.crt");
  files.tls_key_file = dir.File("server.key");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr(absl::StrCat("--tls_cert file ", dir.File("junk.crt"),
                                                           " holds no PEM certificate")));
}

TEST(StartUp, KeyOfAnotherCertificateIsInvalidArgument) {
  TempDir dir;
  MakeCertificate(dir, "server");
  MakeCertificate(dir, "other");
  ServerSecurityFiles files;
  files.tls_cert_file = dir.File("server.crt");
  files.tls_key_file = dir.File("other.key");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("is not the private key of the certificate"));
}

TEST(StartUp, ClientCaWithoutTlsIsInvalidArgument) {
  TempDir dir;
  MakeCertificate(dir, "client");
  ServerSecurityFiles files;
  files.tls_client_ca_file = dir.File("client.crt");
  EXPECT_EQ(LoadServerSecurity(files).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(StartUp, EmptyTokenFileIsInvalidArgumentNamingIt) {
  TempDir dir;
  Write(dir.File("token"), " \n");
  ServerSecurityFiles files;
  files.auth_token_file = dir.File("token");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr(absl::StrCat("--auth_token_file file ", dir.File("token"))));
}

TEST(StartUp, MissingTokenFileIsNotFound) {
  TempDir dir;
  ServerSecurityFiles files;
  files.auth_token_file = dir.File("no_such_token");
  absl::StatusOr<ServerSecurity> s = LoadServerSecurity(files);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.status().message(), HasSubstr(dir.File("no_such_token")));
}

TEST(StartUp, TokenFileIsTrimmedAndTheEnvironmentIsTheFallback) {
  TempDir dir;
  Write(dir.File("token"), "s3cret\n");
  absl::StatusOr<std::string> from_file = LoadAuthToken(dir.File("token"));
  ASSERT_TRUE(from_file.ok()) << from_file.status();
  EXPECT_EQ(*from_file, "s3cret");
  unsetenv(kAuthTokenEnv);
  EXPECT_EQ(*LoadAuthToken(""), "");
  setenv(kAuthTokenEnv, "from-env", 1);
  EXPECT_EQ(*LoadAuthToken(""), "from-env");
  EXPECT_EQ(*LoadAuthToken(dir.File("token")), "s3cret");  // a file wins
  setenv(kAuthTokenEnv, "two words", 1);
  EXPECT_EQ(LoadAuthToken("").status().code(), absl::StatusCode::kInvalidArgument);
  unsetenv(kAuthTokenEnv);
}

TEST(StartUp, TokenWithoutTlsNeedsALoopbackHost) {
  ServerOptions o;
  o.host = "0.0.0.0";
  o.security.auth_token = "s3cret";
  absl::Status s = ValidateServerOptions(o);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("needs a loopback --host"));
  o.host = "127.0.0.1";
  EXPECT_TRUE(ValidateServerOptions(o).ok());
  o.host = "0.0.0.0";
  o.security.auth_token.clear();
  EXPECT_TRUE(ValidateServerOptions(o).ok());
}

TEST(StartUp, LoopbackHosts) {
  for (const char* h : {"localhost", "127.0.0.1", "127.1.2.3", "::1", "[::1]"}) EXPECT_TRUE(IsLoopbackHost(h)) << h;
  for (const char* h : {"0.0.0.0", "10.0.0.1", "::", "sim", "127.0.0", "128.0.0.1", "[::1"}) {
    EXPECT_FALSE(IsLoopbackHost(h)) << h;
  }
}

TEST(StartUp, BadPortsAndLimitsAreInvalidArgument) {
  ServerOptions o;
  o.port = 70000;
  EXPECT_EQ(ValidateServerOptions(o).code(), absl::StatusCode::kInvalidArgument);
  o.port = 0;
  o.metrics_port = -2;
  EXPECT_EQ(ValidateServerOptions(o).code(), absl::StatusCode::kInvalidArgument);
  o.metrics_port = -1;
  o.max_message_bytes = 0;
  EXPECT_EQ(ValidateServerOptions(o).code(), absl::StatusCode::kInvalidArgument);
}

TEST(StartUp, PortInUseIsUnavailable) {
  auto f = Serve(ServerSecurity());
  ASSERT_NE(f, nullptr);
  ServerOptions o;
  o.host = "127.0.0.1";
  o.port = f->server->port();
  FakePolicy other;
  absl::StatusOr<std::unique_ptr<GrpcServer>> s = GrpcServer::Start(o, {&other});
  EXPECT_EQ(s.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(s.status().message(), HasSubstr(absl::StrCat("cannot serve gRPC on 127.0.0.1:", o.port)));
}

}  // namespace
}  // namespace flare::services
