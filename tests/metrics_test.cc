// The metrics wrapper: naming conventions enforced, series shared per label set, HTTP exposition.
#include "services/common/metrics.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <string>

#include "absl/strings/str_cat.h"

namespace flare::metrics {
namespace {

using ::testing::HasSubstr;

TEST(MetricsTest, CounterNameWithoutTotalSuffixIsInvalidArgument) {
  Registry registry;
  absl::StatusOr<CounterFamily> family = registry.AddCounterFamily("flare_sim_steps", "help");
  EXPECT_EQ(family.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(family.status().message(), HasSubstr("'flare_sim_steps'"));
}

TEST(MetricsTest, NameWithoutFlarePrefixIsInvalidArgument) {
  Registry registry;
  absl::StatusOr<GaugeFamily> family = registry.AddGaugeFamily("sim_active_sessions", "help");
  EXPECT_EQ(family.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(family.status().message(), HasSubstr("must start with 'flare_'"));
}

TEST(MetricsTest, GaugeNamedLikeACounterIsInvalidArgument) {
  Registry registry;
  EXPECT_EQ(registry.AddGaugeFamily("flare_things_total", "help").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(MetricsTest, SameNameWithAnotherTypeIsInvalidArgument) {
  Registry registry;
  ASSERT_TRUE(registry.AddGaugeFamily("flare_x_seconds", "help").ok());
  EXPECT_EQ(registry.AddHistogramFamily("flare_x_seconds", "help", {1.0}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(MetricsTest, NonIncreasingBucketsAreInvalidArgument) {
  Registry registry;
  absl::StatusOr<HistogramFamily> family = registry.AddHistogramFamily("flare_x_seconds", "help", {0.1, 0.1});
  EXPECT_EQ(family.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(family.status().message(), HasSubstr("bucket bound 1"));
}

TEST(MetricsTest, MalformedLabelNameIsInvalidArgument) {
  Registry registry;
  absl::StatusOr<CounterFamily> family = registry.AddCounterFamily("flare_x_total", "help");
  ASSERT_TRUE(family.ok()) << family.status();
  absl::StatusOr<Counter> counter = family->WithLabels({{"bad-label", "v"}});
  EXPECT_EQ(counter.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(counter.status().message(), HasSubstr("bad-label"));
}

TEST(MetricsTest, SameLabelsShareOneSeries) {
  Registry registry;
  absl::StatusOr<CounterFamily> family = registry.AddCounterFamily("flare_x_total", "help");
  ASSERT_TRUE(family.ok());
  Counter a = family->WithLabels({{"task", "t"}}).value();
  Counter b = family->WithLabels({{"task", "t"}}).value();
  a.Increment();
  b.Increment(2);
  EXPECT_DOUBLE_EQ(a.Value(), 3.0);
  EXPECT_THAT(registry.TextExposition(), HasSubstr("flare_x_total{task=\"t\"} 3"));
}

TEST(MetricsTest, DefaultHandlesIgnoreUpdates) {
  Counter counter;
  Gauge gauge;
  Histogram histogram;
  counter.Increment();
  gauge.Set(4);
  histogram.Observe(1);
  EXPECT_EQ(counter.Value(), 0.0);
  EXPECT_EQ(gauge.Value(), 0.0);
}

TEST(MetricsTest, ExponentialBucketsMultiplyByFactor) {
  EXPECT_EQ(ExponentialBuckets(0.5, 2.0, 3), (std::vector<double>{0.5, 1.0, 2.0}));
}

std::string HttpGet(int port, const std::string& path) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<uint16_t>(port));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string response;
  if (fd >= 0 && connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0) {
    const std::string request = absl::StrCat("GET ", path, " HTTP/1.0\r\n\r\n");
    if (send(fd, request.data(), request.size(), 0) == static_cast<ssize_t>(request.size())) {
      char buffer[4096];
      ssize_t n = 0;
      while ((n = recv(fd, buffer, sizeof(buffer), 0)) > 0) response.append(buffer, static_cast<size_t>(n));
    }
  }
  if (fd >= 0) close(fd);
  return response;
}

TEST(MetricsTest, ExposerServesRegistryOverHttp) {
  Registry registry;
  Histogram histogram =
      registry.AddHistogramFamily("flare_x_seconds", "help", {0.1, 1.0}).value().WithLabels({}).value();
  histogram.Observe(0.5);
  absl::StatusOr<std::unique_ptr<Exposer>> exposer = Exposer::Start("127.0.0.1:0");
  ASSERT_TRUE(exposer.ok()) << exposer.status();
  (*exposer)->Serve(registry);
  const std::string page = HttpGet((*exposer)->port(), "/metrics");
  EXPECT_THAT(page, HasSubstr("flare_x_seconds_bucket{le=\"1\"} 1"));
  EXPECT_THAT(page, HasSubstr("flare_x_seconds_count 1"));
}

TEST(MetricsTest, ExposerOnAPortInUseIsUnavailable) {
  absl::StatusOr<std::unique_ptr<Exposer>> first = Exposer::Start("127.0.0.1:0");
  ASSERT_TRUE(first.ok()) << first.status();
  const std::string address = absl::StrCat("127.0.0.1:", (*first)->port());
  absl::StatusOr<std::unique_ptr<Exposer>> second = Exposer::Start(address);
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(second.status().message(), HasSubstr(address));
}

}  // namespace
}  // namespace flare::metrics
