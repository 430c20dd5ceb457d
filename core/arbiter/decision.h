// Turning several answers into one: self-consistency voting over sampled replies, and the
// hysteresis the orchestrator applies to monitor verdicts before it swaps adapters.
#pragma once

#include <deque>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/types.h"

namespace flare::arbiter {

// Majority vote over analyses on (recovery_strategy, reset_object). Undecided samples do not vote.
// A tie between the two largest groups, or no decided sample, gives kUndecided (never a coin flip).
// The winner is the winning group's first sample, with failure_timestep the group's median
// (lower median) and confidence the group's share of all samples times its mean confidence.
FailureAnalysis VoteAnalyses(const std::vector<FailureAnalysis>& samples);
// The same for monitor verdicts, on the option letter.
Verdict VoteVerdicts(const std::vector<Verdict>& samples);

// Fires after k of the last n observations were true (k == n: k consecutive). k, n >= 1, k <= n.
class KOfNTrigger {
 public:
  static absl::StatusOr<KOfNTrigger> Create(int k, int n);
  // Records one observation and returns whether the trigger holds now.
  bool Update(bool value);
  void Clear();
  int k() const { return k_; }
  int n() const { return n_; }

 private:
  KOfNTrigger(int k, int n) : k_(k), n_(n) {}
  int k_, n_;
  std::deque<bool> window_;
  int true_count_ = 0;
};

// Confirms a reset skill only after k of the last n verdicts named that same skill, and the scene as
// valid again after k of the last n verdicts said so. Undecided verdicts are skipped (they neither
// confirm nor break a run), so a flaky backend cannot trigger a swap.
class VerdictHysteresis {
 public:
  static absl::StatusOr<VerdictHysteresis> Create(int k, int n);
  struct Decision {
    bool reset_confirmed = false;  // k of n verdicts name `reset_skill`
    std::string reset_skill;
    bool valid_confirmed = false;  // k of n verdicts say the scene is valid
  };
  Decision Update(const Verdict& verdict);
  void Clear();

 private:
  VerdictHysteresis(int k, int n) : k_(k), n_(n) {}
  int k_, n_;
  std::deque<std::string> window_;  // "" for scene valid, else the reset skill
};

}  // namespace flare::arbiter
