// A small HTTP/1.1 POST client over libcurl for model APIs: exponential backoff with jitter on 429
// and 5xx (and on refused connections), honouring Retry-After; no retry on other 4xx; separate connect
// and per-attempt timeouts, bounded by the caller's deadline. Request headers (API keys) never appear
// in statuses or logs. curl stays in the .cc file.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace flare::arbiter {

struct HttpRetryPolicy {
  int max_attempts = 4;             // attempts in all, the first included
  double initial_backoff_s = 0.5;   // before the first retry
  double backoff_multiplier = 2.0;
  double max_backoff_s = 8.0;
  double jitter_fraction = 0.2;     // each delay is scaled by a uniform factor in [1 - j, 1 + j]
  double max_retry_after_s = 60.0;  // a longer Retry-After is not waited for: the call fails
  uint64_t seed = 1;                // jitter is seeded, so runs are reproducible
};

struct HttpClientOptions {
  double connect_timeout_s = 5.0;
  double attempt_timeout_s = 120.0;  // one attempt, connect to last byte
  HttpRetryPolicy retry;
  int max_response_bytes = 32 << 20;
};
absl::Status ValidateHttpClientOptions(const HttpClientOptions& options);

struct HttpRequest {
  std::string url;
  std::vector<std::pair<std::string, std::string>> headers;  // secrets allowed: never logged
  std::string body;
  std::string content_type = "application/json";
  absl::Time deadline = absl::InfiniteFuture();
};

struct HttpResponse {
  int status = 0;
  std::string body;
  std::map<std::string, std::string> headers;  // names lower-cased
  int attempts = 0;
  double elapsed_s = 0;
};

// The delay before retry number `retry` (1-based), jitter drawn from `rng`.
double BackoffDelay_s(const HttpRetryPolicy& policy, int retry, std::mt19937_64& rng);
// A Retry-After value in seconds from now: delta-seconds ("3") or an HTTP date; nullopt if unparsable.
std::optional<double> ParseRetryAfter_s(const std::string& value, absl::Time now);

class HttpClient {
 public:
  explicit HttpClient(HttpClientOptions options);
  ~HttpClient();
  HttpClient(const HttpClient&) = delete;
  HttpClient& operator=(const HttpClient&) = delete;

  // POSTs `request` with retries. A 2xx reply is returned as is. Otherwise, after the retries allowed:
  // 429 RESOURCE_EXHAUSTED, 5xx or unreachable UNAVAILABLE, 400 INVALID_ARGUMENT, 401 UNAUTHENTICATED,
  // 403 PERMISSION_DENIED, 404 NOT_FOUND, other 4xx FAILED_PRECONDITION, a timed-out attempt or a
  // deadline too near for the next attempt DEADLINE_EXCEEDED. Messages carry the URL's host and path,
  // the HTTP status and the start of the body, never the headers. `retries`, if given, receives the
  // number of attempts beyond the first whatever the outcome.
  absl::StatusOr<HttpResponse> Post(const HttpRequest& request, int* retries = nullptr);

  const HttpClientOptions& options() const { return options_; }

 private:
  struct Attempt;
  Attempt RunOnce(const HttpRequest& request, double timeout_s);
  void* AcquireHandle();
  void ReleaseHandle(void* handle);

  HttpClientOptions options_;
  absl::Mutex mu_;
  std::mt19937_64 rng_ ABSL_GUARDED_BY(mu_);
  std::vector<void*> idle_handles_ ABSL_GUARDED_BY(mu_);  // CURL*, reused for keep-alive
};

// The URL without its query string (which may hold a key), for messages.
std::string RedactUrl(const std::string& url);

}  // namespace flare::arbiter
