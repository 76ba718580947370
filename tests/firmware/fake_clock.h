// A settable microsecond clock for host tests. Time moves only when the test (or a fake bus
// that models transfer time) advances it.
#pragma once

#include <stdint.h>

#include "clock.h"

namespace pneumarc {
namespace fake {

class FakeClock : public Clock {
 public:
  explicit FakeClock(uint32_t startUs = 0) : now_(startUs) {}
  uint32_t nowUs() override { return now_; }
  void set(uint32_t us) { now_ = us; }
  void advance(uint32_t us) { now_ += us; }  // wraps at 2^32 like the device clock

 private:
  uint32_t now_;
};

}  // namespace fake
}  // namespace pneumarc
