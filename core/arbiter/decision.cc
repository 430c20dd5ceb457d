#include "core/arbiter/decision.h"

#include <algorithm>
#include <map>

#include "absl/strings/str_cat.h"

namespace flare::arbiter {
namespace {

absl::Status CheckKN(int k, int n) {
  if (n < 1 || k < 1 || k > n) {
    return absl::InvalidArgumentError(absl::StrCat("hysteresis needs 1 <= k <= n, got k=", k, " n=", n));
  }
  return absl::OkStatus();
}

// Groups of equal keys, in order of first appearance; `winner` is the index of the strict
// majority group among them, or -1 on a tie.
template <typename Key>
int Winner(const std::vector<Key>& keys, std::vector<std::vector<int>>* groups) {
  std::vector<Key> seen;
  for (int i = 0; i < static_cast<int>(keys.size()); ++i) {
    auto it = std::find(seen.begin(), seen.end(), keys[i]);
    if (it == seen.end()) {
      seen.push_back(keys[i]);
      groups->push_back({i});
    } else {
      (*groups)[it - seen.begin()].push_back(i);
    }
  }
  int best = -1;
  size_t best_size = 0;
  bool tie = false;
  for (int g = 0; g < static_cast<int>(groups->size()); ++g) {
    const size_t size = (*groups)[g].size();
    if (size > best_size) {
      best = g;
      best_size = size;
      tie = false;
    } else if (size == best_size) {
      tie = true;
    }
  }
  return tie ? -1 : best;
}

template <typename T>
void SumAudit(const std::vector<T>& samples, T* out) {
  out->model_calls = out->http_retries = out->parse_failures = 0;
  out->latency_ms = 0;
  for (const T& s : samples) {
    out->model_calls += s.model_calls;
    out->http_retries += s.http_retries;
    out->parse_failures += s.parse_failures;
    out->latency_ms = std::max(out->latency_ms, s.latency_ms);
  }
}

}  // namespace

FailureAnalysis VoteAnalyses(const std::vector<FailureAnalysis>& samples) {
  std::vector<std::pair<int, std::string>> keys;
  std::vector<int> index;
  for (int i = 0; i < static_cast<int>(samples.size()); ++i) {
    const FailureAnalysis& s = samples[i];
    if (s.recovery_strategy != RecoveryStrategy::kRetry && s.recovery_strategy != RecoveryStrategy::kReset) continue;
    keys.push_back({static_cast<int>(s.recovery_strategy), s.reset_object});
    index.push_back(i);
  }
  FailureAnalysis out;
  std::vector<std::vector<int>> groups;
  const int g = keys.empty() ? -1 : Winner(keys, &groups);
  if (g < 0) {
    out.recovery_strategy = RecoveryStrategy::kUndecided;
    out.undecided_reason = keys.empty() ? absl::StrCat("none of ", samples.size(), " samples gave a valid answer")
                                        : absl::StrCat("self-consistency vote tied over ", keys.size(), " valid samples");
    if (!samples.empty()) {
      out.backend = samples[0].backend;
      out.raw_response = samples.back().raw_response;
    }
    SumAudit(samples, &out);
    return out;
  }
  std::vector<int> members;
  for (int m : groups[g]) members.push_back(index[m]);
  out = samples[members[0]];
  std::vector<int> steps;
  double confidence = 0;
  for (int m : members) {
    steps.push_back(samples[m].failure_timestep);
    confidence += samples[m].confidence;
  }
  std::sort(steps.begin(), steps.end());
  out.failure_timestep = steps[(steps.size() - 1) / 2];
  out.confidence = (confidence / members.size()) * members.size() / samples.size();
  SumAudit(samples, &out);
  return out;
}

Verdict VoteVerdicts(const std::vector<Verdict>& samples) {
  std::vector<std::string> keys;
  std::vector<int> index;
  for (int i = 0; i < static_cast<int>(samples.size()); ++i) {
    if (samples[i].undecided) continue;
    keys.push_back(samples[i].option);
    index.push_back(i);
  }
  Verdict out;
  std::vector<std::vector<int>> groups;
  const int g = keys.empty() ? -1 : Winner(keys, &groups);
  if (g < 0) {
    if (!samples.empty()) {
      out.step = samples[0].step;
      out.backend = samples[0].backend;
      out.raw_response = samples.back().raw_response;
    }
    out.undecided = true;
    out.rationale = keys.empty() ? "no sample gave a valid answer" : "self-consistency vote tied";
    SumAudit(samples, &out);
    return out;
  }
  out = samples[index[groups[g][0]]];
  out.confidence = static_cast<double>(groups[g].size()) / samples.size();
  SumAudit(samples, &out);
  return out;
}

absl::StatusOr<KOfNTrigger> KOfNTrigger::Create(int k, int n) {
  if (auto st = CheckKN(k, n); !st.ok()) return st;
  return KOfNTrigger(k, n);
}

bool KOfNTrigger::Update(bool value) {
  window_.push_back(value);
  true_count_ += value ? 1 : 0;
  if (static_cast<int>(window_.size()) > n_) {
    true_count_ -= window_.front() ? 1 : 0;
    window_.pop_front();
  }
  return true_count_ >= k_;
}

void KOfNTrigger::Clear() {
  window_.clear();
  true_count_ = 0;
}

absl::StatusOr<VerdictHysteresis> VerdictHysteresis::Create(int k, int n) {
  if (auto st = CheckKN(k, n); !st.ok()) return st;
  return VerdictHysteresis(k, n);
}

VerdictHysteresis::Decision VerdictHysteresis::Update(const Verdict& verdict) {
  Decision d;
  if (verdict.undecided) return d;
  window_.push_back(verdict.scene_valid ? "" : verdict.reset_skill);
  if (static_cast<int>(window_.size()) > n_) window_.pop_front();
  const std::string& latest = window_.back();
  const int count = static_cast<int>(std::count(window_.begin(), window_.end(), latest));
  if (count >= k_) {
    if (latest.empty()) {
      d.valid_confirmed = true;
    } else {
      d.reset_confirmed = true;
      d.reset_skill = latest;
    }
  }
  return d;
}

void VerdictHysteresis::Clear() { window_.clear(); }

}  // namespace flare::arbiter
