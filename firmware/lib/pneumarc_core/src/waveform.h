// Commanded pressure profiles for segments 2-4 (the paper's Section "Design Axes and
// Experimental Protocol", Eqs. 4-5 and Table 1), computed in integer arithmetic so that the
// PC simulator and the ATmega328P produce the same values bit for bit.
//
//   sinusoid   s(t, phi)   = p_max / 2 * (1 + sin(2 pi t / T + phi))               (Eq. 4)
//   triangle   tri(t; phi) = p_max * [min(3 tau' / T, 2 - 3 tau' / T)]^+,
//              tau' = (t - phi T / 2 pi) mod T                                      (Eq. 5)
//
//   kind         segment 2        segment 3        segment 4                        (Table 1)
//   axial        0                s(t, 0)          0
//   circular     s(t, 0)          s(t, 2pi/3)      s(t, 4pi/3)
//   triangular   tri(t; 2pi/3)    tri(t; 0)        tri(t; 4pi/3)
//
// Time is a tick index k in [0, N) within a period of N ticks, so t / T = k / N exactly. A
// phase of 2pi/3 is N/3 ticks, which is an integer number of thirds of a tick; all phase
// arithmetic is done in thirds of a tick, modulo 3N, and is therefore exact for every N.
//
// Accuracy (proved in waveform.cpp, checked in tests/firmware/test_waveform): against the
// exact formulas, a triangle value is off by at most 0.5 mpsi (one rounding); a sinusoid value
// by at most 0.5 + p_max * 1.155 / 65536 mpsi, i.e. 0.677 mpsi at p_max = 10 psi.
#pragma once

#include <stdint.h>

#include "status.h"

namespace pneumarc {

// Segments 2, 3 and 4, in that order, in every uint16_t[kDrivenSegments] below.
constexpr uint8_t kDrivenSegments = 3;

enum class WaveformKind : uint8_t {
  kIdle = 0,  // every segment at 0
  kAxial,
  kCircular,
  kTriangular,
  kCount
};

// Name of a kind for logs and tests ("idle", "axial", ...); never returns nullptr.
const char* waveformKindName(WaveformKind kind);

// The paper's period T = 1 / f = 10 s, at the firmware's 100 Hz tick.
constexpr uint16_t kDefaultPeriodTicks = 1000;
// Shortest period at which the three phase offsets (0, N/3, 2N/3 ticks) are distinct ticks.
constexpr uint16_t kMinPeriodTicks = 3;
// Longest period for which a phase in thirds of a tick, 3N, fits in 16 bits; every product
// in waveform.cpp is bounded for it (see there).
constexpr uint16_t kMaxPeriodTicks = 21845;

struct WaveformParams {
  WaveformKind kind;
  uint16_t pmaxMpsi;     // p_max in milli-psi; > 0 unless kind is kIdle
  uint16_t periodTicks;  // N = T / tick, in [kMinPeriodTicks, kMaxPeriodTicks]
};

// kOk, or kInvalidArgument for an unknown kind, a period out of range, or p_max = 0 for a
// kind other than kIdle.
Status validateWaveform(const WaveformParams& params) PNEUMARC_NODISCARD;

// Pressures in milli-psi for segments 2, 3, 4 at tick `tick` of the period. Returns
// kInvalidArgument (and leaves `outMpsi` untouched) for invalid params or tick >= periodTicks.
Status waveformAt(const WaveformParams& params, uint16_t tick, uint16_t outMpsi[kDrivenSegments]) PNEUMARC_NODISCARD;

// What the firmware calls once per tick. Starts idle.
class WaveformGenerator {
 public:
  WaveformGenerator();

  // Switches to `kind` at tick 0 of its period. On kInvalidArgument the generator keeps its
  // previous waveform and tick, so a rejected command does not disturb the running trial.
  Status start(WaveformKind kind, uint16_t pmaxMpsi, uint16_t periodTicks = kDefaultPeriodTicks) PNEUMARC_NODISCARD;

  // Switches to idle: every following next() gives zeros.
  void stop();

  // Writes the pressures for the current tick, then advances by one tick (modulo the period).
  void next(uint16_t outMpsi[kDrivenSegments]);

  const WaveformParams& params() const { return params_; }
  uint16_t tick() const { return tick_; }  // the tick the next call to next() will output

 private:
  WaveformParams params_;
  uint16_t tick_;
};

}  // namespace pneumarc
