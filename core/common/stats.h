// Small statistics used when reporting success rates and latencies.
#pragma once

#include <vector>

namespace flare {

struct Interval {
  double lo = 0, hi = 0;
};

// Wilson score interval for `successes` out of `trials` at z (1.96 for 95%).
Interval WilsonInterval(int successes, int trials, double z = 1.96);

// Exact two-sided McNemar test for paired trials: `only_a` pairs that only A won and `only_b`
// that only B won. Under "A and B are equally good" each of those n pairs goes either way with
// probability 1/2, so p = min(1, 2 P(Binomial(n, 1/2) <= min(only_a, only_b))); 1 when n = 0.
double McNemarExactP(int only_a, int only_b);

// The q-quantile (0..1) of `values` by linear interpolation; 0 for an empty vector.
double Quantile(std::vector<double> values, double q);

}  // namespace flare
