// A fixed-rate tick on a wrap-safe microsecond clock. Slots lie on a grid t0 + k*period;
// a tick that starts late, a tick whose work is still running when the next slot comes,
// and slots skipped altogether are each counted, never hidden.
#pragma once

#include <stdint.h>

#include "clock.h"

namespace pneumarc {

struct TickStart {
  uint32_t slotUs;  // the grid time this tick stands for (telemetry's time_us)
  uint32_t lateUs;  // how long after its slot the tick started
  uint32_t missed;  // slots skipped before this one
  bool late;        // lateUs above the lateness threshold
};

class TickScheduler {
 public:
  // A tick counts as late when it starts more than a quarter period after its slot.
  static constexpr uint32_t kLateFractionDivisor = 4;

  void begin(uint32_t nowUs, uint32_t periodUs) {
    periodUs_ = periodUs;
    nextSlotUs_ = nowUs;
  }
  bool due(uint32_t nowUs) const { return reached(nowUs, nextSlotUs_); }
  // Starts the due tick. Call only when due(nowUs).
  TickStart start(uint32_t nowUs);
  // The previous tick's work was still running when its successor's slot came.
  void countOverrun() { ++overruns_; }

  uint32_t periodUs() const { return periodUs_; }
  uint32_t nextSlotUs() const { return nextSlotUs_; }
  uint32_t ticks() const { return ticks_; }
  uint32_t lateTicks() const { return late_; }
  uint32_t overruns() const { return overruns_; }
  uint32_t missedSlots() const { return missed_; }

 private:
  uint32_t periodUs_ = 10000;
  uint32_t nextSlotUs_ = 0;
  uint32_t ticks_ = 0;
  uint32_t late_ = 0;
  uint32_t overruns_ = 0;
  uint32_t missed_ = 0;
};

}  // namespace pneumarc
