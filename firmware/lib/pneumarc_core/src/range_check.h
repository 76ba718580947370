// Inputs checked against the range they were trained on (shared/readout_format.md §8).
//
// A readout is a linear fit over the counts it was trained on; beyond them its estimate is an
// extrapolation that nothing has checked. An InputRange holds, per checked pouch, the lowest and
// highest clamped count (clamp(raw, 0, 32767), as the readout centres its samples) that training
// fed to the readout, widened by the generator's stated margin. A tick is out of range when any
// checked pouch's clamped count is below its minimum or above its maximum. RangeCheck keeps the
// flag set for `holdTicks` ticks from such a tick on (the readout's L: while that sample is in
// the window an estimate is made from), and says which pouches left the range on which side.
//
// Plain C++ with no Arduino dependency: the readout uses one, and a controller that acts on
// estimates can check its own inputs the same way with another.
#pragma once

#include <stdint.h>

#include "readout.h"
#include "status.h"

namespace pneumarc {

// Does not own its arrays: they must outlive every RangeCheck configured with it. On AVR the
// two count tables are in program memory (PNEUMARC_PROGMEM, read with readProgmemInt16) and the
// pouch indices in RAM; elsewhere all three are ordinary arrays.
struct InputRange {
  uint8_t count;             // checked pouches, 0..kMaxSensors; 0 checks nothing
  const uint8_t* pouches;    // [count] pouch indices 0..4, strictly ascending
  const int16_t* minCounts;  // [count] lowest clamped count in range, 0..32767; flash on AVR
  const int16_t* maxCounts;  // [count] highest clamped count in range, minCounts[i]..32767; flash on AVR
};

// Pouches outside the range on one tick: bit p for pouch p (P1 = bit 0).
struct RangeViolation {
  uint8_t belowMask;
  uint8_t aboveMask;
};

// kOk, or kInvalidArgument for count > 5, a null array with count > 0, pouches not strictly
// ascending in 0..4, a minimum below 0 or a maximum below its minimum.
Status validateInputRange(const InputRange& range) PNEUMARC_NODISCARD;

// Which of the range's pouches have a clamped count of `raw` (indexed by pouch) below their
// minimum or above their maximum. `range` must be valid.
RangeViolation checkInputRange(const InputRange& range, const int16_t (&raw)[kMaxSensors]);

// The training range of the compiled-in readout (readout_weights.h's kReadoutRangeMinCounts
// and kReadoutRangeMaxCounts over its kReadoutSensors), or count 0 when the header has none.
InputRange defaultReadoutRange();

class RangeCheck {
 public:
  // Validates and keeps `range` (checking nothing when its count is 0) and clears the hold.
  // kInvalidArgument for an invalid range or holdTicks 0; the check is then disabled.
  Status configure(const InputRange& range, uint8_t holdTicks) PNEUMARC_NODISCARD;

  bool enabled() const { return range_.count != 0; }

  // One tick of raw counts (indexed by pouch). True when this tick is flagged: a checked pouch
  // is out of range now or was within the last holdTicks - 1 ticks. Always false when disabled.
  bool update(const int16_t (&raw)[kMaxSensors]);

  // The pouches out of range on the latest tick (no hold); zero masks when disabled.
  RangeViolation last() const { return last_; }

  // Forgets the hold (as after a reset of the readout's history).
  void reset() { ticksLeft_ = 0; }

 private:
  InputRange range_ = {0, nullptr, nullptr, nullptr};
  RangeViolation last_ = {0, 0};
  uint8_t holdTicks_ = 0;
  uint8_t ticksLeft_ = 0;
};

}  // namespace pneumarc
