// Small statistics used when reporting success rates and latencies.
#pragma once

#include <vector>

namespace flare {

struct Interval {
  double lo = 0, hi = 0;
};

// Wilson score interval for `successes` out of `trials` at z (1.96 for 95%).
Interval WilsonInterval(int successes, int trials, double z = 1.96);

// The q-quantile (0..1) of `values` by linear interpolation; 0 for an empty vector.
double Quantile(std::vector<double> values, double q);

}  // namespace flare
