#include "range_check.h"

#include "progmem.h"
#include "readout_weights.h"

namespace pneumarc {

namespace {

int16_t clampCount(int16_t raw) { return raw < 0 ? static_cast<int16_t>(0) : raw; }  // int16 <= 32767 already

#if defined(PNEUMARC_READOUT_HAS_RANGE)
// A header with a training range (shared/readout_format.md §8) defines PNEUMARC_READOUT_HAS_RANGE
// and the two tables; one without (an older or a test header) leaves the check off.
constexpr bool rangeTablesValid() {
  for (uint8_t i = 0; i < kReadoutSensorCount; ++i) {
    if (kReadoutRangeMinCounts[i] < 0 || kReadoutRangeMaxCounts[i] < kReadoutRangeMinCounts[i]) return false;
  }
  return true;
}
static_assert(sizeof(kReadoutRangeMinCounts) == 2 * kReadoutSensorCount, "one range minimum per sensor");
static_assert(sizeof(kReadoutRangeMaxCounts) == 2 * kReadoutSensorCount, "one range maximum per sensor");
static_assert(rangeTablesValid(), "readout_weights.h: range minima must be 0..32767 and maxima at least the minima");

// Copied at compile time into program memory on AVR, as readout.cpp copies the weights: the
// header's own arrays are never odr-used, so the range costs the Uno no RAM.
struct DefaultRangeTables {
  int16_t minCounts[kReadoutSensorCount];
  int16_t maxCounts[kReadoutSensorCount];
};

constexpr DefaultRangeTables copyDefaultRange() {
  DefaultRangeTables out{};
  for (uint8_t i = 0; i < kReadoutSensorCount; ++i) {
    out.minCounts[i] = kReadoutRangeMinCounts[i];
    out.maxCounts[i] = kReadoutRangeMaxCounts[i];
  }
  return out;
}

constexpr DefaultRangeTables kDefaultRangeTables PNEUMARC_PROGMEM = copyDefaultRange();
#endif

}  // namespace

Status validateInputRange(const InputRange& range) {
  if (range.count == 0) return Status::kOk;
  if (range.count > kMaxSensors) return Status::kInvalidArgument;
  if (range.pouches == nullptr || range.minCounts == nullptr || range.maxCounts == nullptr) {
    return Status::kInvalidArgument;
  }
  for (uint8_t i = 0; i < range.count; ++i) {
    if (range.pouches[i] >= kMaxSensors || (i > 0 && range.pouches[i] <= range.pouches[i - 1])) {
      return Status::kInvalidArgument;
    }
    const int16_t lo = readProgmemInt16(&range.minCounts[i]);
    const int16_t hi = readProgmemInt16(&range.maxCounts[i]);
    if (lo < 0 || hi < lo) return Status::kInvalidArgument;
  }
  return Status::kOk;
}

RangeViolation checkInputRange(const InputRange& range, const int16_t (&raw)[kMaxSensors]) {
  RangeViolation v = {0, 0};
  for (uint8_t i = 0; i < range.count; ++i) {
    const uint8_t p = range.pouches[i];
    const int16_t c = clampCount(raw[p]);
    const uint8_t bit = static_cast<uint8_t>(1u << p);
    if (c < readProgmemInt16(&range.minCounts[i])) {
      v.belowMask |= bit;
    } else if (c > readProgmemInt16(&range.maxCounts[i])) {
      v.aboveMask |= bit;
    }
  }
  return v;
}

InputRange defaultReadoutRange() {
#if defined(PNEUMARC_READOUT_HAS_RANGE)
  // The readout's own sensor table (readout.cpp's copy of kReadoutSensors), not a second one here.
  return InputRange{kReadoutSensorCount, defaultReadoutModel().sensors, kDefaultRangeTables.minCounts,
                    kDefaultRangeTables.maxCounts};
#else
  return InputRange{0, nullptr, nullptr, nullptr};
#endif
}

Status RangeCheck::configure(const InputRange& range, uint8_t holdTicks) {
  range_ = InputRange{0, nullptr, nullptr, nullptr};
  holdTicks_ = 0;
  ticksLeft_ = 0;
  last_ = RangeViolation{0, 0};
  if (validateInputRange(range) != Status::kOk || (range.count != 0 && holdTicks == 0)) {
    return Status::kInvalidArgument;
  }
  range_ = range;
  holdTicks_ = holdTicks;
  return Status::kOk;
}

bool RangeCheck::update(const int16_t (&raw)[kMaxSensors]) {
  last_ = checkInputRange(range_, raw);
  if ((last_.belowMask | last_.aboveMask) != 0) ticksLeft_ = holdTicks_;
  if (ticksLeft_ == 0) return false;
  --ticksLeft_;
  return true;
}

}  // namespace pneumarc
