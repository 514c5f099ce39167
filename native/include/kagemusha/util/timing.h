#pragma once
// Wall-clock timing of pipeline stages (reported in takes and benchmarks).
#include <chrono>

namespace kagemusha {

using Clock = std::chrono::steady_clock;

inline double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

}  // namespace kagemusha
