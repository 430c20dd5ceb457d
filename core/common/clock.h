// The monotonic clock the project times things with (latencies, rates, ETAs), in seconds.
#pragma once

#include <chrono>

namespace flare {

inline double NowS() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace flare
