// Monotonic microsecond clock. Wraps at 2^32 us (about 71.6 min); compare times only by
// unsigned differences (`now - then`), never by `<`.
#pragma once

#include <stdint.h>

namespace pneumarc {

class Clock {
 public:
  virtual uint32_t nowUs() = 0;

 protected:
  ~Clock() = default;
};

// True once `now` has reached or passed `deadline`, correct across the 2^32 wrap as long as
// the two are less than 2^31 us (35 min) apart.
inline bool reached(uint32_t now, uint32_t deadline) { return static_cast<int32_t>(now - deadline) >= 0; }

}  // namespace pneumarc
