// Prometheus metrics for the services: a registry of metric families, cheap handles to update one
// labelled series, and an HTTP exposer that serves the registry at /metrics.
//
// Conventions enforced at creation (see ARCHITECTURE.md): names start with "flare_", counters end in
// "_total"; durations are observed in seconds. Labels must stay low-cardinality (task, method,
// adapter, outcome): never put a session or episode id in a label value.
//
// prometheus-cpp stays behind forward declarations so that this header is cheap to include.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace prometheus {
class Counter;
class Gauge;
class Histogram;
template <typename T>
class Family;
}  // namespace prometheus

namespace flare::metrics {

using Labels = std::map<std::string, std::string>;

// Handles to one series. Copyable, thread-safe, valid while their Registry lives. A default-constructed
// handle ignores updates, so optional instrumentation needs no null checks.
class Counter {
 public:
  Counter() = default;
  // `amount` must be >= 0 (negative amounts are ignored, as counters only go up).
  void Increment(double amount = 1.0) const;
  double Value() const;

 private:
  friend class CounterFamily;
  explicit Counter(prometheus::Counter* metric) : metric_(metric) {}
  prometheus::Counter* metric_ = nullptr;
};

class Gauge {
 public:
  Gauge() = default;
  void Set(double value) const;
  void Increment(double amount = 1.0) const;
  void Decrement(double amount = 1.0) const;
  double Value() const;

 private:
  friend class GaugeFamily;
  explicit Gauge(prometheus::Gauge* metric) : metric_(metric) {}
  prometheus::Gauge* metric_ = nullptr;
};

class Histogram {
 public:
  Histogram() = default;
  void Observe(double value) const;

 private:
  friend class HistogramFamily;
  explicit Histogram(prometheus::Histogram* metric) : metric_(metric) {}
  prometheus::Histogram* metric_ = nullptr;
};

// A metric family: one name, one series per distinct label set. WithLabels returns the same series
// for the same labels; INVALID_ARGUMENT for a malformed label name.
class CounterFamily {
 public:
  absl::StatusOr<Counter> WithLabels(const Labels& labels) const;

 private:
  friend class Registry;
  explicit CounterFamily(prometheus::Family<prometheus::Counter>* family) : family_(family) {}
  prometheus::Family<prometheus::Counter>* family_;
};

class GaugeFamily {
 public:
  absl::StatusOr<Gauge> WithLabels(const Labels& labels) const;

 private:
  friend class Registry;
  explicit GaugeFamily(prometheus::Family<prometheus::Gauge>* family) : family_(family) {}
  prometheus::Family<prometheus::Gauge>* family_;
};

class HistogramFamily {
 public:
  absl::StatusOr<Histogram> WithLabels(const Labels& labels) const;

 private:
  friend class Registry;
  HistogramFamily(prometheus::Family<prometheus::Histogram>* family, std::vector<double> bucket_bounds)
      : family_(family), bucket_bounds_(std::move(bucket_bounds)) {}
  prometheus::Family<prometheus::Histogram>* family_;
  std::vector<double> bucket_bounds_;
};

// Upper bounds start, start * factor, ..., count of them (Prometheus' exponential buckets).
std::vector<double> ExponentialBuckets(double start, double factor, int count);
// Bounds from 100 us to about 6.5 s, a factor of 2 apart: fits simulator steps and renders.
std::vector<double> DefaultLatencyBuckets_s();

class Registry {
 public:
  Registry();
  ~Registry();
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  // Adding an existing name with the same type returns the existing family; with another type,
  // INVALID_ARGUMENT. Names that break the conventions above are INVALID_ARGUMENT.
  absl::StatusOr<CounterFamily> AddCounterFamily(const std::string& name, const std::string& help);
  absl::StatusOr<GaugeFamily> AddGaugeFamily(const std::string& name, const std::string& help);
  // `bucket_bounds` strictly increasing; the +Inf bucket is implicit.
  absl::StatusOr<HistogramFamily> AddHistogramFamily(const std::string& name, const std::string& help,
                                                     std::vector<double> bucket_bounds);

  // The text exposition format, as served at /metrics.
  std::string TextExposition() const;

 private:
  friend class Exposer;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Serves registries over HTTP at /metrics until destroyed.
class Exposer {
 public:
  // `bind_address` is "host:port", e.g. "0.0.0.0:9101"; port 0 picks a free port (see port()).
  // UNAVAILABLE when the address cannot be bound.
  static absl::StatusOr<std::unique_ptr<Exposer>> Start(const std::string& bind_address);
  ~Exposer();
  Exposer(const Exposer&) = delete;
  Exposer& operator=(const Exposer&) = delete;

  // Adds a registry to the output. The exposer keeps only a weak reference: a registry destroyed
  // first just disappears from /metrics.
  void Serve(const Registry& registry);
  // The bound TCP port.
  int port() const;

 private:
  struct Impl;
  explicit Exposer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::metrics
