#include "services/common/security.h"

#include <grpcpp/grpcpp.h>
#include <grpcpp/support/client_interceptor.h>
#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace flare::services {
namespace {

// `flag` names the option the path came from, so that the message says what to fix.
absl::StatusOr<std::string> ReadFile(const std::string& path, const std::string& flag) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    const int err = errno;
    const std::string why = absl::StrCat("--", flag, " file ", path, " cannot be read (", std::strerror(err), ")");
    return err == EACCES ? absl::PermissionDeniedError(why) : absl::NotFoundError(why);
  }
  std::ostringstream s;
  s << in.rdbuf();
  if (s.str().empty()) return absl::InvalidArgumentError(absl::StrCat("--", flag, " file ", path, " is empty"));
  return s.str();
}

struct BioFree {
  void operator()(BIO* b) const { BIO_free(b); }
};
struct X509Free {
  void operator()(X509* x) const { X509_free(x); }
};
struct PkeyFree {
  void operator()(EVP_PKEY* k) const { EVP_PKEY_free(k); }
};
using BioPtr = std::unique_ptr<BIO, BioFree>;
using X509Ptr = std::unique_ptr<X509, X509Free>;
using PkeyPtr = std::unique_ptr<EVP_PKEY, PkeyFree>;

BioPtr MemBio(const std::string& pem) { return BioPtr(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size()))); }

// The first certificate of a PEM chain; INVALID_ARGUMENT when there is none.
absl::StatusOr<X509Ptr> FirstCertificate(const std::string& pem, const std::string& flag, const std::string& path) {
  BioPtr bio = MemBio(pem);
  X509Ptr cert(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  if (cert == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " file ", path, " holds no PEM certificate"));
  }
  return cert;
}

// Never prompts for a passphrase: encrypted keys are refused.
int NoPassphrase(char*, int, int, void*) { return 0; }

absl::Status CheckKeyPair(const std::string& cert_pem, const std::string& key_pem, const std::string& cert_flag,
                          const std::string& cert_path, const std::string& key_flag, const std::string& key_path) {
  absl::StatusOr<X509Ptr> cert = FirstCertificate(cert_pem, cert_flag, cert_path);
  if (!cert.ok()) return cert.status();
  BioPtr bio = MemBio(key_pem);
  PkeyPtr key(PEM_read_bio_PrivateKey(bio.get(), nullptr, &NoPassphrase, nullptr));
  ERR_clear_error();
  if (key == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("--", key_flag, " file ", key_path, " holds no unencrypted PEM private key"));
  }
  if (X509_check_private_key(cert->get(), key.get()) != 1) {
    ERR_clear_error();
    return absl::InvalidArgumentError(absl::StrCat("--", key_flag, " file ", key_path,
                                                   " is not the private key of the certificate in --", cert_flag,
                                                   " file ", cert_path));
  }
  return absl::OkStatus();
}

// Cert and key (both or neither) read and checked into `cert_pem` / `key_pem`.
absl::Status LoadKeyPair(const std::string& cert_flag, const std::string& cert_path, const std::string& key_flag,
                         const std::string& key_path, std::string* cert_pem, std::string* key_pem) {
  if (cert_path.empty() != key_path.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("--", cert_flag, " and --", key_flag,
                                                   " go together: give both or neither (got only --",
                                                   cert_path.empty() ? key_flag : cert_flag, ")"));
  }
  if (cert_path.empty()) return absl::OkStatus();
  absl::StatusOr<std::string> cert = ReadFile(cert_path, cert_flag);
  if (!cert.ok()) return cert.status();
  absl::StatusOr<std::string> key = ReadFile(key_path, key_flag);
  if (!key.ok()) return key.status();
  if (absl::Status s = CheckKeyPair(*cert, *key, cert_flag, cert_path, key_flag, key_path); !s.ok()) return s;
  *cert_pem = *std::move(cert);
  *key_pem = *std::move(key);
  return absl::OkStatus();
}

absl::StatusOr<std::string> LoadRoots(const std::string& flag, const std::string& path) {
  absl::StatusOr<std::string> pem = ReadFile(path, flag);
  if (!pem.ok()) return pem.status();
  if (absl::StatusOr<X509Ptr> c = FirstCertificate(*pem, flag, path); !c.ok()) return c.status();
  return pem;
}

// Adds `authorization: Bearer <token>` to the initial metadata of every call on the channel.
class BearerTokenInterceptor : public grpc::experimental::Interceptor {
 public:
  explicit BearerTokenInterceptor(const std::string* header) : header_(header) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(grpc::experimental::InterceptionHookPoints::PRE_SEND_INITIAL_METADATA)) {
      methods->GetSendInitialMetadata()->emplace("authorization", *header_);
    }
    methods->Proceed();
  }

 private:
  const std::string* header_;  // owned by the factory, which the channel keeps
};

class BearerTokenInterceptorFactory : public grpc::experimental::ClientInterceptorFactoryInterface {
 public:
  explicit BearerTokenInterceptorFactory(const std::string& token) : header_(absl::StrCat("Bearer ", token)) {}
  grpc::experimental::Interceptor* CreateClientInterceptor(grpc::experimental::ClientRpcInfo*) override {
    return new BearerTokenInterceptor(&header_);
  }

 private:
  const std::string header_;
};

}  // namespace

std::string ServerSecurity::Describe() const {
  std::string out = !tls() ? "plaintext" : client_ca_pem.empty() ? "TLS" : "mTLS";
  if (!auth_token.empty()) absl::StrAppend(&out, ", bearer token");
  return out;
}

absl::StatusOr<std::string> LoadAuthToken(const std::string& file) {
  std::string raw, source;
  if (!file.empty()) {
    absl::StatusOr<std::string> content = ReadFile(file, "auth_token_file");
    if (!content.ok()) return content.status();
    raw = *std::move(content);
    source = absl::StrCat("--auth_token_file file ", file);
  } else {
    const char* env = std::getenv(kAuthTokenEnv);
    if (env == nullptr) return std::string();
    raw = env;
    source = absl::StrCat("environment variable ", kAuthTokenEnv);
  }
  std::string token(absl::StripAsciiWhitespace(raw));
  if (token.empty()) return absl::InvalidArgumentError(absl::StrCat(source, " holds no token (only whitespace)"));
  for (char c : token) {
    // What may follow "Bearer " in an HTTP/2 header value: visible ASCII.
    if (c < 0x21 || c > 0x7e) {
      return absl::InvalidArgumentError(
          absl::StrCat(source, ": the token may hold visible ASCII characters only (no spaces or control bytes)"));
    }
  }
  return token;
}

bool ConstantTimeEquals(absl::string_view secret, absl::string_view presented) {
  unsigned char diff = secret.size() == presented.size() ? 0 : 1;
  for (size_t i = 0; i < secret.size(); ++i) {
    const unsigned char p = i < presented.size() ? static_cast<unsigned char>(presented[i]) : 0;
    diff |= static_cast<unsigned char>(secret[i]) ^ p;
  }
  return diff == 0;
}

absl::StatusOr<ServerSecurity> LoadServerSecurity(const ServerSecurityFiles& files) {
  ServerSecurity out;
  if (absl::Status s = LoadKeyPair("tls_cert", files.tls_cert_file, "tls_key", files.tls_key_file,
                                   &out.cert_chain_pem, &out.private_key_pem);
      !s.ok()) {
    return s;
  }
  if (!files.tls_client_ca_file.empty()) {
    if (!out.tls()) {
      return absl::InvalidArgumentError("--tls_client_ca needs --tls_cert and --tls_key (client certificates are "
                                        "verified only over TLS)");
    }
    absl::StatusOr<std::string> ca = LoadRoots("tls_client_ca", files.tls_client_ca_file);
    if (!ca.ok()) return ca.status();
    out.client_ca_pem = *std::move(ca);
  }
  absl::StatusOr<std::string> token = LoadAuthToken(files.auth_token_file);
  if (!token.ok()) return token.status();
  out.auth_token = *std::move(token);
  return out;
}

absl::StatusOr<ClientSecurity> LoadClientSecurity(const ClientSecurityFiles& files) {
  ClientSecurity out;
  out.tls = files.tls || !files.tls_ca_file.empty() || !files.tls_cert_file.empty() || !files.tls_key_file.empty();
  if (absl::Status s = LoadKeyPair("tls_cert", files.tls_cert_file, "tls_key", files.tls_key_file,
                                   &out.cert_chain_pem, &out.private_key_pem);
      !s.ok()) {
    return s;
  }
  if (!files.tls_ca_file.empty()) {
    absl::StatusOr<std::string> ca = LoadRoots("tls_ca", files.tls_ca_file);
    if (!ca.ok()) return ca.status();
    out.root_certs_pem = *std::move(ca);
  }
  if (!files.tls_server_name.empty() && !out.tls) {
    return absl::InvalidArgumentError("--tls_server_name needs TLS (--tls_ca, or --tls)");
  }
  out.server_name = files.tls_server_name;
  absl::StatusOr<std::string> token = LoadAuthToken(files.auth_token_file);
  if (!token.ok()) return token.status();
  out.auth_token = *std::move(token);
  return out;
}

std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ClientSecurity& security,
                                           int max_receive_message_bytes) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(max_receive_message_bytes);
  std::shared_ptr<grpc::ChannelCredentials> creds;
  if (security.tls) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = security.root_certs_pem;
    ssl.pem_cert_chain = security.cert_chain_pem;
    ssl.pem_private_key = security.private_key_pem;
    creds = grpc::SslCredentials(ssl);
    if (!security.server_name.empty()) args.SetSslTargetNameOverride(security.server_name);
  } else {
    creds = grpc::InsecureChannelCredentials();
  }
  if (security.auth_token.empty()) return grpc::CreateCustomChannel(address, creds, args);
  std::vector<std::unique_ptr<grpc::experimental::ClientInterceptorFactoryInterface>> interceptors;
  interceptors.push_back(std::make_unique<BearerTokenInterceptorFactory>(security.auth_token));
  return grpc::experimental::CreateCustomChannelWithInterceptors(address, creds, args, std::move(interceptors));
}

}  // namespace flare::services
