#include "tick_scheduler.h"

namespace pneumarc {

TickStart TickScheduler::start(uint32_t nowUs) {
  TickStart t{};
  const uint32_t behind = nowUs - nextSlotUs_;
  t.missed = behind / periodUs_;
  t.slotUs = nextSlotUs_ + t.missed * periodUs_;
  t.lateUs = nowUs - t.slotUs;
  t.late = t.lateUs > periodUs_ / kLateFractionDivisor;
  nextSlotUs_ = t.slotUs + periodUs_;
  ++ticks_;
  missed_ += t.missed;
  if (t.late) ++late_;
  return t;
}

}  // namespace pneumarc
