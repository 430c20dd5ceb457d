#include "services/common/metrics.h"

#include <cmath>
#include <exception>
#include <utility>

#include <prometheus/counter.h>
#include <prometheus/exposer.h>
#include <prometheus/family.h>
#include <prometheus/gauge.h>
#include <prometheus/histogram.h>
#include <prometheus/registry.h>
#include <prometheus/text_serializer.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace flare::metrics {
namespace {

// prometheus-cpp reports bad names and label sets by throwing; no exception leaves this file.
template <typename Fn>
auto CatchToStatus(const std::string& what, Fn&& fn) -> absl::StatusOr<decltype(fn())> {
  try {
    return fn();
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": ", e.what()));
  }
}

absl::Status CheckConventions(const std::string& name, bool is_counter) {
  if (!absl::StartsWith(name, "flare_")) {
    return absl::InvalidArgumentError(absl::StrCat("metric name '", name, "' must start with 'flare_'"));
  }
  if (is_counter != absl::EndsWith(name, "_total")) {
    return absl::InvalidArgumentError(absl::StrCat("metric name '", name, "': only counters end in '_total', ",
                                                   "and every counter does"));
  }
  return absl::OkStatus();
}

std::string LabelsText(const Labels& labels) {
  std::string out = "{";
  for (const auto& [key, value] : labels) {
    absl::StrAppend(&out, out.size() > 1 ? "," : "", key, "=\"", value, "\"");
  }
  return out + "}";
}

}  // namespace

void Counter::Increment(double amount) const {
  if (metric_ != nullptr) metric_->Increment(amount);
}
double Counter::Value() const { return metric_ != nullptr ? metric_->Value() : 0.0; }

void Gauge::Set(double value) const {
  if (metric_ != nullptr) metric_->Set(value);
}
void Gauge::Increment(double amount) const {
  if (metric_ != nullptr) metric_->Increment(amount);
}
void Gauge::Decrement(double amount) const {
  if (metric_ != nullptr) metric_->Decrement(amount);
}
double Gauge::Value() const { return metric_ != nullptr ? metric_->Value() : 0.0; }

void Histogram::Observe(double value) const {
  if (metric_ != nullptr) metric_->Observe(value);
}

absl::StatusOr<Counter> CounterFamily::WithLabels(const Labels& labels) const {
  return CatchToStatus(absl::StrCat("labels ", LabelsText(labels)),
                       [&] { return Counter(&family_->Add(labels)); });
}

absl::StatusOr<Gauge> GaugeFamily::WithLabels(const Labels& labels) const {
  return CatchToStatus(absl::StrCat("labels ", LabelsText(labels)),
                       [&] { return Gauge(&family_->Add(labels)); });
}

absl::StatusOr<Histogram> HistogramFamily::WithLabels(const Labels& labels) const {
  return CatchToStatus(absl::StrCat("labels ", LabelsText(labels)),
                       [&] { return Histogram(&family_->Add(labels, bucket_bounds_)); });
}

std::vector<double> ExponentialBuckets(double start, double factor, int count) {
  std::vector<double> bounds;
  bounds.reserve(count > 0 ? count : 0);
  double bound = start;
  for (int i = 0; i < count; ++i, bound *= factor) bounds.push_back(bound);
  return bounds;
}

std::vector<double> DefaultLatencyBuckets_s() { return ExponentialBuckets(1e-4, 2.0, 17); }

struct Registry::Impl {
  // Shared because the exposer holds the registry through a weak pointer.
  std::shared_ptr<prometheus::Registry> registry = std::make_shared<prometheus::Registry>();
};

Registry::Registry() : impl_(std::make_unique<Impl>()) {}
Registry::~Registry() = default;

absl::StatusOr<CounterFamily> Registry::AddCounterFamily(const std::string& name, const std::string& help) {
  if (auto status = CheckConventions(name, /*is_counter=*/true); !status.ok()) return status;
  return CatchToStatus(absl::StrCat("counter '", name, "'"), [&] {
    return CounterFamily(&prometheus::BuildCounter().Name(name).Help(help).Register(*impl_->registry));
  });
}

absl::StatusOr<GaugeFamily> Registry::AddGaugeFamily(const std::string& name, const std::string& help) {
  if (auto status = CheckConventions(name, /*is_counter=*/false); !status.ok()) return status;
  return CatchToStatus(absl::StrCat("gauge '", name, "'"), [&] {
    return GaugeFamily(&prometheus::BuildGauge().Name(name).Help(help).Register(*impl_->registry));
  });
}

absl::StatusOr<HistogramFamily> Registry::AddHistogramFamily(const std::string& name, const std::string& help,
                                                             std::vector<double> bucket_bounds) {
  if (auto status = CheckConventions(name, /*is_counter=*/false); !status.ok()) return status;
  if (bucket_bounds.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("histogram '", name, "' needs at least one bucket bound"));
  }
  for (size_t i = 0; i < bucket_bounds.size(); ++i) {
    if (!std::isfinite(bucket_bounds[i]) || (i > 0 && bucket_bounds[i] <= bucket_bounds[i - 1])) {
      return absl::InvalidArgumentError(absl::StrCat("histogram '", name, "': bucket bound ", i, " = ",
                                                     bucket_bounds[i], " is not finite and increasing"));
    }
  }
  return CatchToStatus(absl::StrCat("histogram '", name, "'"), [&] {
    return HistogramFamily(&prometheus::BuildHistogram().Name(name).Help(help).Register(*impl_->registry),
                           std::move(bucket_bounds));
  });
}

std::string Registry::TextExposition() const {
  return prometheus::TextSerializer().Serialize(impl_->registry->Collect());
}

struct Exposer::Impl {
  std::unique_ptr<prometheus::Exposer> exposer;
};

Exposer::Exposer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Exposer::~Exposer() = default;

absl::StatusOr<std::unique_ptr<Exposer>> Exposer::Start(const std::string& bind_address) {
  auto impl = std::make_unique<Impl>();
  // civetweb throws when it cannot bind (address in use, malformed address).
  try {
    impl->exposer = std::make_unique<prometheus::Exposer>(bind_address);
  } catch (const std::exception& e) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve metrics on '", bind_address, "': ", e.what()));
  }
  return std::unique_ptr<Exposer>(new Exposer(std::move(impl)));
}

void Exposer::Serve(const Registry& registry) {
  impl_->exposer->RegisterCollectable(registry.impl_->registry);
}

int Exposer::port() const {
  const std::vector<int> ports = impl_->exposer->GetListeningPorts();
  return ports.empty() ? 0 : ports.front();
}

}  // namespace flare::metrics
