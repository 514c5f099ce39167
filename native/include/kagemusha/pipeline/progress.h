#pragma once
// The progress contract of the pipeline's long jobs.
#include <algorithm>
#include <functional>
#include <stdexcept>
#include <string>

namespace kagemusha {

// Called with (fraction done 0..1, message); return false to cancel (the job
// then throws Cancelled and leaves no take behind).
using ProgressCallback = std::function<bool(double, const std::string&)>;

class Cancelled : public std::runtime_error {
 public:
  Cancelled() : std::runtime_error("cancelled by the user; no take was written") {}
};

// Report to `progress` (if any), clamping the fraction; throws Cancelled when
// the callback asks to stop.
inline void report_progress(const ProgressCallback& progress, double fraction, const std::string& message) {
  if (progress && !progress(std::clamp(fraction, 0.0, 1.0), message)) throw Cancelled();
}

}  // namespace kagemusha
