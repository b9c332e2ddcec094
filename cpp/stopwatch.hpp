// A stop-watch for per-stage timings: lap() returns the microseconds since the last lap.
#pragma once

#include <chrono>

namespace qpwbc {

class Stopwatch {
 public:
  Stopwatch() : last_(std::chrono::steady_clock::now()) {}
  /// Microseconds since construction or the previous lap.
  double lap() {
    const auto now = std::chrono::steady_clock::now();
    const double us = std::chrono::duration<double, std::micro>(now - last_).count();
    last_ = now;
    return us;
  }

 private:
  std::chrono::steady_clock::time_point last_;
};

}  // namespace qpwbc
