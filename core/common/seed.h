// Seed mixing shared by everything that derives one seed from others (evaluation trials, faults per
// episode, augmentation attempts), so that one rule gives the same numbers wherever it is applied.
#pragma once

#include <cstdint>

namespace flare {

// SplitMix64's output function (Steele, Lea and Flood 2014): a bijection on 64 bits whose outputs
// for consecutive or xor-related inputs are statistically independent.
inline uint64_t SplitMix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

}  // namespace flare
