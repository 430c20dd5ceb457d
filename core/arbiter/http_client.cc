#include "core/arbiter/http_client.h"

#include <curl/curl.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <mutex>
#include <thread>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace flare::arbiter {
namespace {

void GlobalInit() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

struct Sink {
  std::string* body;
  size_t limit;
  bool overflow = false;
};

size_t OnBody(char* data, size_t size, size_t count, void* user) {
  auto* sink = static_cast<Sink*>(user);
  const size_t n = size * count;
  if (sink->body->size() + n > sink->limit) {
    sink->overflow = true;
    return 0;  // aborts the transfer
  }
  sink->body->append(data, n);
  return n;
}

size_t OnHeader(char* data, size_t size, size_t count, void* user) {
  auto* headers = static_cast<std::map<std::string, std::string>*>(user);
  const size_t n = size * count;
  absl::string_view line(data, n);
  const size_t colon = line.find(':');
  if (colon != absl::string_view::npos) {
    (*headers)[absl::AsciiStrToLower(line.substr(0, colon))] =
        std::string(absl::StripAsciiWhitespace(line.substr(colon + 1)));
  } else if (absl::StartsWith(line, "HTTP/")) {
    headers->clear();  // a new response (after 100-continue or a redirect)
  }
  return n;
}

std::string BodyExcerpt(const std::string& body) {
  std::string s = body.substr(0, 300);
  for (char& c : s) {
    if (c == '\n' || c == '\r') c = ' ';
  }
  return body.size() > 300 ? s + "..." : s;
}

absl::Status StatusForHttp(int status, const std::string& what) {
  if (status == 429) return absl::ResourceExhaustedError(what);
  if (status >= 500) return absl::UnavailableError(what);
  if (status == 400) return absl::InvalidArgumentError(what);
  if (status == 401) return absl::UnauthenticatedError(what);
  if (status == 403) return absl::PermissionDeniedError(what);
  if (status == 404) return absl::NotFoundError(what);
  return absl::FailedPreconditionError(what);
}

}  // namespace

struct HttpClient::Attempt {
  CURLcode code = CURLE_OK;
  std::string curl_error;
  bool overflow = false;
  HttpResponse response;
};

std::string RedactUrl(const std::string& url) { return url.substr(0, url.find('?')); }

absl::Status ValidateHttpClientOptions(const HttpClientOptions& o) {
  const HttpRetryPolicy& r = o.retry;
  if (!(o.connect_timeout_s > 0)) return absl::InvalidArgumentError(absl::StrCat("connect_timeout_s ", o.connect_timeout_s, " <= 0"));
  if (!(o.attempt_timeout_s > 0)) return absl::InvalidArgumentError(absl::StrCat("attempt_timeout_s ", o.attempt_timeout_s, " <= 0"));
  if (r.max_attempts < 1 || r.max_attempts > 20) {
    return absl::InvalidArgumentError(absl::StrCat("max_attempts ", r.max_attempts, " is outside [1, 20]"));
  }
  if (!(r.initial_backoff_s >= 0) || !(r.max_backoff_s >= r.initial_backoff_s) || !(r.backoff_multiplier >= 1)) {
    return absl::InvalidArgumentError(absl::StrCat("backoff needs 0 <= initial (", r.initial_backoff_s, ") <= max (",
                                                   r.max_backoff_s, ") and multiplier (", r.backoff_multiplier, ") >= 1"));
  }
  if (!(r.jitter_fraction >= 0 && r.jitter_fraction < 1)) {
    return absl::InvalidArgumentError(absl::StrCat("jitter_fraction ", r.jitter_fraction, " is outside [0, 1)"));
  }
  if (!(r.max_retry_after_s >= 0)) return absl::InvalidArgumentError("max_retry_after_s is negative");
  return absl::OkStatus();
}

double BackoffDelay_s(const HttpRetryPolicy& p, int retry, std::mt19937_64& rng) {
  const double base = std::min(p.max_backoff_s, p.initial_backoff_s * std::pow(p.backoff_multiplier, retry - 1));
  std::uniform_real_distribution<double> u(1.0 - p.jitter_fraction, 1.0 + p.jitter_fraction);
  return base * u(rng);
}

std::optional<double> ParseRetryAfter_s(const std::string& value, absl::Time now) {
  const std::string v(absl::StripAsciiWhitespace(value));
  double seconds = 0;
  if (absl::SimpleAtod(v, &seconds)) {
    if (!(seconds >= 0) || !std::isfinite(seconds)) return std::nullopt;
    return seconds;
  }
  absl::Time when;
  std::string err;
  if (absl::ParseTime("%a, %d %b %Y %H:%M:%S GMT", v, absl::UTCTimeZone(), &when, &err)) {
    return std::max(0.0, absl::ToDoubleSeconds(when - now));
  }
  return std::nullopt;
}

HttpClient::HttpClient(HttpClientOptions options) : options_(std::move(options)), rng_(options_.retry.seed) {
  GlobalInit();
}

HttpClient::~HttpClient() {
  absl::MutexLock lock(&mu_);
  for (void* h : idle_handles_) curl_easy_cleanup(static_cast<CURL*>(h));
}

void* HttpClient::AcquireHandle() {
  {
    absl::MutexLock lock(&mu_);
    if (!idle_handles_.empty()) {
      void* h = idle_handles_.back();
      idle_handles_.pop_back();
      return h;
    }
  }
  return curl_easy_init();
}

void HttpClient::ReleaseHandle(void* handle) {
  absl::MutexLock lock(&mu_);
  if (idle_handles_.size() < 8) {
    idle_handles_.push_back(handle);
  } else {
    curl_easy_cleanup(static_cast<CURL*>(handle));
  }
}

HttpClient::Attempt HttpClient::RunOnce(const HttpRequest& request, double timeout_s) {
  Attempt a;
  CURL* curl = static_cast<CURL*>(AcquireHandle());
  if (curl == nullptr) {
    a.code = CURLE_FAILED_INIT;
    a.curl_error = "curl_easy_init failed";
    return a;
  }
  curl_easy_reset(curl);
  // The header list holds the secrets; it is freed on every path below and never printed.
  std::unique_ptr<curl_slist, decltype(&curl_slist_free_all)> headers(nullptr, &curl_slist_free_all);
  curl_slist* list = curl_slist_append(nullptr, absl::StrCat("Content-Type: ", request.content_type).c_str());
  list = curl_slist_append(list, "Expect:");  // no 100-continue round trip
  for (const auto& [name, value] : request.headers) list = curl_slist_append(list, absl::StrCat(name, ": ", value).c_str());
  headers.reset(list);
  char error[CURL_ERROR_SIZE] = {0};
  Sink sink{&a.response.body, static_cast<size_t>(options_.max_response_bytes)};
  curl_easy_setopt(curl, CURLOPT_URL, request.url.c_str());
  curl_easy_setopt(curl, CURLOPT_POST, 1L);
  curl_easy_setopt(curl, CURLOPT_POSTFIELDS, request.body.data());
  curl_easy_setopt(curl, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(request.body.size()));
  curl_easy_setopt(curl, CURLOPT_HTTPHEADER, headers.get());
  curl_easy_setopt(curl, CURLOPT_NOSIGNAL, 1L);
  curl_easy_setopt(curl, CURLOPT_CONNECTTIMEOUT_MS, static_cast<long>(std::ceil(options_.connect_timeout_s * 1000)));
  curl_easy_setopt(curl, CURLOPT_TIMEOUT_MS, std::max(1L, static_cast<long>(std::ceil(timeout_s * 1000))));
  curl_easy_setopt(curl, CURLOPT_WRITEFUNCTION, &OnBody);
  curl_easy_setopt(curl, CURLOPT_WRITEDATA, &sink);
  curl_easy_setopt(curl, CURLOPT_HEADERFUNCTION, &OnHeader);
  curl_easy_setopt(curl, CURLOPT_HEADERDATA, &a.response.headers);
  curl_easy_setopt(curl, CURLOPT_ERRORBUFFER, error);

  a.code = curl_easy_perform(curl);
  a.overflow = sink.overflow;
  a.curl_error = error[0] ? error : curl_easy_strerror(a.code);
  long status = 0;
  curl_easy_getinfo(curl, CURLINFO_RESPONSE_CODE, &status);
  a.response.status = static_cast<int>(status);
  curl_easy_setopt(curl, CURLOPT_HTTPHEADER, nullptr);
  curl_easy_setopt(curl, CURLOPT_ERRORBUFFER, nullptr);
  ReleaseHandle(curl);
  return a;
}

absl::StatusOr<HttpResponse> HttpClient::Post(const HttpRequest& request, int* retries) {
  const absl::Time start = absl::Now();
  const std::string where = RedactUrl(request.url);
  const HttpRetryPolicy& policy = options_.retry;
  absl::Status last = absl::UnknownError("no attempt made");
  int attempt = 0;
  if (retries != nullptr) *retries = 0;
  while (attempt < policy.max_attempts) {
    const double remaining_s = absl::ToDoubleSeconds(request.deadline - absl::Now());
    if (remaining_s <= 0.001) {
      return absl::DeadlineExceededError(absl::StrCat("POST ", where, ": the deadline passed after ", attempt,
                                                      " attempts; last: ", last.message()));
    }
    ++attempt;
    if (retries != nullptr) *retries = attempt - 1;
    const double timeout_s = std::min(options_.attempt_timeout_s, remaining_s);
    Attempt a = RunOnce(request, timeout_s);
    a.response.attempts = attempt;
    a.response.elapsed_s = absl::ToDoubleSeconds(absl::Now() - start);

    bool retryable = false;
    std::optional<double> retry_after_s;
    if (a.code != CURLE_OK) {
      if (a.overflow) {
        return absl::ResourceExhaustedError(absl::StrCat("POST ", where, ": the reply exceeds ",
                                                         options_.max_response_bytes, " bytes"));
      }
      if (a.code == CURLE_OPERATION_TIMEDOUT) {
        return absl::DeadlineExceededError(absl::StrCat("POST ", where, ": no complete reply within ", timeout_s,
                                                        " s (attempt ", attempt, "): ", a.curl_error));
      }
      last = absl::UnavailableError(absl::StrCat("POST ", where, ": ", a.curl_error));
      retryable = a.code == CURLE_COULDNT_CONNECT || a.code == CURLE_RECV_ERROR || a.code == CURLE_SEND_ERROR ||
                  a.code == CURLE_GOT_NOTHING || a.code == CURLE_PARTIAL_FILE;
      if (!retryable) return last;
    } else if (a.response.status >= 200 && a.response.status < 300) {
      return std::move(a.response);
    } else {
      const int s = a.response.status;
      last = StatusForHttp(s, absl::StrCat("POST ", where, ": HTTP ", s, " after ", attempt, " attempts: ",
                                           BodyExcerpt(a.response.body)));
      retryable = s == 429 || s >= 500;
      if (!retryable) return last;
      auto it = a.response.headers.find("retry-after");
      if (it != a.response.headers.end()) retry_after_s = ParseRetryAfter_s(it->second, absl::Now());
    }
    if (attempt >= policy.max_attempts) break;
    double delay_s;
    if (retry_after_s.has_value()) {
      if (*retry_after_s > policy.max_retry_after_s) {
        return absl::Status(last.code(), absl::StrCat(last.message(), " (Retry-After ", *retry_after_s,
                                                      " s exceeds the ", policy.max_retry_after_s, " s allowed)"));
      }
      delay_s = *retry_after_s;
    } else {
      absl::MutexLock lock(&mu_);
      delay_s = BackoffDelay_s(policy, attempt, rng_);
    }
    if (absl::Now() + absl::Seconds(delay_s) >= request.deadline) {
      return absl::DeadlineExceededError(absl::StrCat("POST ", where, ": the next retry (in ", delay_s,
                                                      " s) would pass the deadline; last: ", last.message()));
    }
    std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
  }
  return last;
}

}  // namespace flare::arbiter
