// Linear readout of the bending angle from the pouch pressures (weights format v2).
//
//   theta(t) = b + sum_i sum_k W[i][k] * s_i(t - k)
//
// over m selected sensors (any subset of the 5 pouches, in pouch order) and L lags, evaluated
// every tick in integer arithmetic only. The host folds the standardisation and the float
// weights into the integers below; shared/readout_format.md is the specification it emulates
// bit for bit. In short, per tick:
//
//   d_i      = clamp(raw[sensor_i], 0, 32767) - centre_i       int16, |d_i| <= 32767
//   acc      = sum_{i<m} sum_{k<L} W[i][k] * d_i(t - k)        exact; |acc| < 2^39
//   y        = acc + bias                                      int64, |bias| < 2^46
//   theta    = saturate_int32((y + (shift ? 1 << (shift - 1) : 0)) >> shift)   millidegrees
//
// `>>` is an arithmetic shift (floor division by 2^shift), so the rounding is half up (towards
// +infinity). d_i(t - k) is 0 for ticks before the first push after a reset (the window is
// padded with the centre) and the result says `warming` until L samples are in.
//
// No overflow, for any int16 weights and any int16 count the ADC can produce: |d| <= 32767 and
// |W| <= 32768 give |W * d| <= 2^30 - 2^15 < 2^30 per term; m * L <= 511 terms give
// |acc| < 511 * 2^30 < 2^39, so a 40-bit signed accumulator is exact. With |bias| < 2^46,
// |y| < 2^47 and the rounding term (< 2^30) fits int64 with room to spare.
//
// Negative raw counts are clamped to 0 before centring: a 0.5-4.5 V transducer cannot drive a
// single-ended ADS1115 input below ground, so a negative count is offset noise near 0 V. The
// raw value itself is still streamed to the host unchanged.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "progmem.h"
#include "sample_history.h"
#include "status.h"

namespace pneumarc {

constexpr uint8_t kReadoutFormatVersion = 2;
constexpr uint8_t kMaxSensors = 5;          // pouches on the sensing column, indices 0..4
constexpr uint16_t kMaxReadoutTerms = 511;  // m * L bound used by the no-overflow proof
constexpr uint8_t kMaxReadoutLags = 102;    // kMaxSensors * 102 = 510 <= kMaxReadoutTerms
constexpr uint8_t kMaxReadoutShift = 30;
constexpr int64_t kReadoutBiasLimit = static_cast<int64_t>(1) << 46;  // |bias| < kReadoutBiasLimit
constexpr int16_t kMaxCentreCounts = 32767;                           // largest count of a single-ended ADS1115 input

// A readout model. Does not own its arrays: they must outlive every Readout configured with it.
// On AVR the weights are in program memory (PNEUMARC_PROGMEM, progmem.h) in the first 64 KB of
// flash, where the kernel reads them with `lpm`; sensors and centres are in RAM. Elsewhere all
// three are ordinary arrays. Every `weights` argument in this header follows the same rule.
struct ReadoutModel {
  uint8_t sensorCount;          // m, 1..kMaxSensors
  uint8_t lags;                 // L, 1..kMaxReadoutLags
  const uint8_t* sensors;       // [m] pouch indices 0..4, strictly ascending
  const int16_t* centreCounts;  // [m] training mean of each selected sensor, ADC counts 0..32767
  const int16_t* weights;       // [m * L] row-major: weights[i * L + k] multiplies d_i(t - k); flash on AVR
  int64_t bias;                 // |bias| < 2^46, in units of 2^-shift millidegrees
  uint8_t shift;                // 0..kMaxReadoutShift
};

struct ReadoutResult {
  int32_t thetaMdeg;  // estimated bending angle, millidegrees
  bool warming;       // fewer than L samples since the last reset; older lags were taken as 0
  bool saturated;     // the rounded value did not fit int32 and was clipped to its limit
};

// kOk, or kInvalidArgument for a null array, m or L out of range, sensors not strictly
// ascending in 0..4, a centre outside 0..32767, |bias| >= 2^46 or shift > 30.
Status validateReadoutModel(const ReadoutModel& model) PNEUMARC_NODISCARD;

// CRC-32/ISO-HDLC (zlib.crc32) of the canonical serialisation of `model` documented in
// shared/readout_format.md. Identifies the weights in telemetry; the host computes the same.
uint32_t readoutModelHash(const ReadoutModel& model);

// CRC-32/ISO-HDLC update: reflected polynomial 0xEDB88320. Start with 0 (the pre- and
// post-inversion are inside), feed the previous return value to continue.
uint32_t readoutCrc32Update(uint32_t crc, const uint8_t* data, size_t len);

// The model compiled in from firmware/include/readout_weights.h.
const ReadoutModel& defaultReadoutModel();

// kOk when defaultReadoutModel(), read the way the readout reads it (its weights through
// program memory on AVR), hashes to the header's kReadoutWeightsHash; kInvalidArgument if not.
// Catches a weights table placed beyond the 64 KB that `lpm` reaches (the 16-bit pointer to it
// is silently truncated: the linker does not complain) and a header whose hash does not match
// its arrays. Costs one CRC-32 over the model: 63,266 cycles (4 ms at 16 MHz) for 5 x 20 on the
// atmega2560, so call it at start-up.
Status verifyDefaultReadoutModel() PNEUMARC_NODISCARD;

// d = clamp(raw, 0, 32767) - centre, for centre in 0..32767.
inline int16_t centreSample(int16_t raw, int16_t centreCounts) {
  return static_cast<int16_t>((raw < 0 ? 0 : raw) - centreCounts);
}

// Exact sum_{r<rows} sum_{k<lags} weights[r * lags + k] * samples[r * rowStride + k], for any
// int16 values, rows * lags <= kMaxReadoutTerms, lags <= rowStride <= lags + 127. `weights` in
// program memory on AVR (read with readProgmemInt16), `samples` in RAM.
int64_t readoutDotPortable(const int16_t* weights, const int16_t* samples, uint8_t rows, uint8_t lags,
                           uint8_t rowStride);

#if defined(__AVR__)
// Hand-written AVR kernel (readout_avr.S), bit-identical to readoutDotPortable; weights in the
// first 64 KB of flash (`lpm`), samples in RAM.
extern "C" int64_t pneumarcReadoutDotAvr(const int16_t* weights, const int16_t* samples, uint8_t rows, uint8_t lags,
                                         uint8_t rowStride);
inline int64_t readoutDot(const int16_t* weights, const int16_t* samples, uint8_t rows, uint8_t lags,
                          uint8_t rowStride) {
  return pneumarcReadoutDotAvr(weights, samples, rows, lags, rowStride);
}
#else
inline int64_t readoutDot(const int16_t* weights, const int16_t* samples, uint8_t rows, uint8_t lags,
                          uint8_t rowStride) {
  return readoutDotPortable(weights, samples, rows, lags, rowStride);
}
#endif

// floor((y + 2^(shift-1)) / 2^shift) (round half up) for shift 1..63 and |y| < 2^62; y for shift 0.
int64_t readoutRoundShiftPortable(int64_t y, uint8_t shift);

#if defined(__AVR__)
// Hand-written AVR version (readout_avr.S), bit-identical to readoutRoundShiftPortable.
extern "C" int64_t pneumarcRoundShiftAvr(int64_t y, uint8_t shift);
inline int64_t readoutRoundShift(int64_t y, uint8_t shift) { return pneumarcRoundShiftAvr(y, shift); }
#else
inline int64_t readoutRoundShift(int64_t y, uint8_t shift) { return readoutRoundShiftPortable(y, shift); }
#endif

// theta = saturate_int32((acc + bias + rounding) >> shift); sets *saturated when clipped.
// Requires |acc| < 2^39, |bias| < 2^46, shift <= 30 (what validateReadoutModel enforces).
int32_t readoutFinish(int64_t acc, int64_t bias, uint8_t shift, bool* saturated);

// The readout with its history of L = kLags centred samples per selected sensor.
template <uint8_t kLags>
class Readout {
 public:
  static_assert(kLags >= 1 && kLags <= kMaxReadoutLags, "kLags must be 1..kMaxReadoutLags");
  static_assert(static_cast<uint16_t>(kMaxSensors) * kLags <= kMaxReadoutTerms, "accumulator proof needs m*L <= 511");

  using History = SampleHistory<kMaxSensors, kLags>;

  Readout() : model_(), configured_(false) {}

  // Validates `model` (its lags must equal kLags), keeps it and clears the history.
  Status configure(const ReadoutModel& model) PNEUMARC_NODISCARD {
    if (model.lags != kLags) return Status::kInvalidArgument;
    const Status s = validateReadoutModel(model);
    if (s != Status::kOk) return s;
    model_ = model;
    configured_ = true;
    history_.clear();
    return Status::kOk;
  }

  bool configured() const { return configured_; }
  const ReadoutModel& model() const { return model_; }
  const History& history() const { return history_; }

  // Forgets every sample; the readout is warming again.
  void reset() { history_.clear(); }

  // Clamps and centres the selected sensors of one tick of raw ADS1115 counts (indexed by
  // pouch) and stores them. kNotReady before configure().
  Status push(const int16_t (&raw)[kMaxSensors]) PNEUMARC_NODISCARD {
    if (!configured_) return Status::kNotReady;
    int16_t d[kMaxSensors];
    for (uint8_t i = 0; i < model_.sensorCount; ++i)
      d[i] = centreSample(raw[model_.sensors[i]], model_.centreCounts[i]);
    history_.push(d, model_.sensorCount);
    return Status::kOk;
  }

  // The estimate over the current window. kNotReady before configure().
  Status estimate(ReadoutResult* out) const PNEUMARC_NODISCARD {
    if (!configured_) return Status::kNotReady;
    const int64_t acc = readoutDot(model_.weights, history_.window(0), model_.sensorCount, kLags, History::kRowStride);
    out->thetaMdeg = readoutFinish(acc, model_.bias, model_.shift, &out->saturated);
    out->warming = !history_.warm();
    return Status::kOk;
  }

  // push() then estimate(): one tick.
  Status update(const int16_t (&raw)[kMaxSensors], ReadoutResult* out) PNEUMARC_NODISCARD {
    const Status s = push(raw);
    if (s != Status::kOk) return s;
    return estimate(out);
  }

 private:
  ReadoutModel model_;
  bool configured_;
  History history_;
};

}  // namespace pneumarc
