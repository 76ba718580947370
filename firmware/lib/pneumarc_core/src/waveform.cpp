#include "waveform.h"

#include "sine_table.h"

#if PNEUMARC_SINE_TABLE_FORMAT != 1
#error "sine_table.h has an unexpected format; regenerate it with tools/gen_sine_table.py"
#endif

// Every product below is computed in uint32_t by explicit casts: int is 16 bits on the AVR and
// 32 on the PC, and an implicit promotion would make the two builds differ.
//
// Overflow bounds, with N <= kMaxPeriodTicks = 21845, D = 3N <= 65535, p_max <= 65535:
//   phase x < D;  x * 1024 < 2^26;  step * r <= 201 * 65535 < 2^24;
//   p_max * A + 2^15 <= 65535 * 65536 + 32768 < 2^32 (A in [0, 65536]);
//   2 * p_max * n + N <= 2 * 65535 * 21845 + 21845 < 2^32 (n <= N).
//
// Sinusoid error bound, in units of 1/32768 of the sine (an LSB):
//   table entries are rounded to within 0.5 LSB, and linear interpolation between two entries
//   keeps that bound (a convex combination of errors);
//   interpolating the true sine over a step h = (pi/2)/256 rad errs by at most
//   h^2/8 * max|sin''| = 0.1542 LSB;
//   the interpolated value is rounded to an integer: 0.5 LSB.
// So |sineQ15 - 32768 sin| <= 1.1542 LSB. s = p_max/2 (1 + sin) then errs by at most
// p_max/2 * 1.1542/32768 = p_max * 1.1542/65536 mpsi before its own rounding to 0.5 mpsi.

namespace pneumarc {

namespace {

const char* const kKindNames[] = {"idle", "axial", "circular", "triangular"};
static_assert(sizeof(kKindNames) / sizeof(kKindNames[0]) == static_cast<unsigned>(WaveformKind::kCount),
              "kKindNames must list every WaveformKind");

constexpr uint32_t kSineFullScale = sine_table::kFullScale;            // sin = 1
constexpr uint32_t kStepsPerQuadrant = sine_table::kQuarterIntervals;  // 256
constexpr uint32_t kStepsPerCycle = 4 * kStepsPerQuadrant;             // 1024
static_assert(kStepsPerQuadrant == 256, "quadrant and index are split with >> 8 and & 0xFF");
static_assert(sine_table::kMaxStep <= 201, "the overflow bound above assumes steps of at most 201");
static_assert(static_cast<uint32_t>(kMaxPeriodTicks) * 3 <= 0xFFFFu, "3N must fit in 16 bits");

uint32_t quarter(uint32_t i) {
#if defined(__AVR__)
  return pgm_read_word(&sine_table::kQuarter[i]);
#else
  return sine_table::kQuarter[i];
#endif
}

// 32768 * (1 + sin(2 pi x / d)), rounded, in [0, 65536]; x < d <= 65535.
uint32_t sineOffsetQ15(uint32_t x, uint32_t d) {
  const uint32_t scaled = x * kStepsPerCycle;  // position in table steps, times d
  const uint32_t q = scaled / d;               // whole steps, < 1024
  const uint32_t r = scaled - q * d;           // remaining fraction of a step, times d
  const uint32_t quadrant = q >> 8;
  const uint32_t i = q & 0xFF;
  // In quadrants 1 and 3 the sine runs down the table: interpolate from entry 255 - i up to
  // 256 - i by (d - r) / d, which is the same straight line as from 256 - i down by r / d.
  uint32_t lo;
  uint32_t step;
  uint32_t frac;
  if (quadrant & 1u) {
    lo = quarter(255 - i);
    step = quarter(256 - i) - lo;
    frac = d - r;
  } else {
    lo = quarter(i);
    step = quarter(i + 1) - lo;
    frac = r;
  }
  const uint32_t magnitude = lo + (step * frac + d / 2) / d;  // |sin| * 32768, rounded
  return (quadrant & 2u) ? kSineFullScale - magnitude : kSineFullScale + magnitude;
}

// Eq. 4 at phase x (thirds of a tick, in [0, 3N)): p_max/2 (1 + sin(2 pi x / 3N)), rounded.
uint16_t sinusoidMpsi(uint16_t pmaxMpsi, uint32_t x, uint32_t periodTicks) {
  const uint32_t a = sineOffsetQ15(x, 3 * periodTicks);
  return static_cast<uint16_t>((static_cast<uint32_t>(pmaxMpsi) * a + 0x8000u) >> 16);
}

// Eq. 5 at tau' = x thirds of a tick, x in [0, 3N): 3 tau' / T = x / N, so the value is
// p_max * x / N rising, p_max * (2N - x) / N falling, 0 from x = 2N; rounded half up.
uint16_t triangleMpsi(uint16_t pmaxMpsi, uint32_t x, uint32_t periodTicks) {
  uint32_t n;
  if (x <= periodTicks) {
    n = x;
  } else if (x < 2 * periodTicks) {
    n = 2 * periodTicks - x;
  } else {
    return 0;
  }
  return static_cast<uint16_t>((2 * static_cast<uint32_t>(pmaxMpsi) * n + periodTicks) / (2 * periodTicks));
}

// (3 * tick + offsetThirds) mod 3N for tick < N and offsetThirds < 3N.
uint32_t phaseThirds(uint16_t tick, uint32_t offsetThirds, uint32_t periodTicks) {
  const uint32_t x = 3 * static_cast<uint32_t>(tick) + offsetThirds;
  const uint32_t d = 3 * periodTicks;
  return x >= d ? x - d : x;
}

// The body of waveformAt for params already validated and tick < periodTicks.
void compute(const WaveformParams& params, uint16_t tick, uint16_t out[kDrivenSegments]) {
  const uint32_t n = params.periodTicks;
  switch (params.kind) {
    case WaveformKind::kAxial:
      out[0] = 0;
      out[1] = sinusoidMpsi(params.pmaxMpsi, phaseThirds(tick, 0, n), n);
      out[2] = 0;
      return;
    case WaveformKind::kCircular:
      // s(t, phi) with phi = 0, 2pi/3, 4pi/3: the phase leads by 0, N, 2N thirds.
      out[0] = sinusoidMpsi(params.pmaxMpsi, phaseThirds(tick, 0, n), n);
      out[1] = sinusoidMpsi(params.pmaxMpsi, phaseThirds(tick, n, n), n);
      out[2] = sinusoidMpsi(params.pmaxMpsi, phaseThirds(tick, 2 * n, n), n);
      return;
    case WaveformKind::kTriangular:
      // tri(tau; phi) with phi = 2pi/3, 0, 4pi/3: tau' = tau - phi T / 2 pi lags by N, 0, 2N
      // thirds, i.e. leads by 2N, 0, N thirds modulo 3N.
      out[0] = triangleMpsi(params.pmaxMpsi, phaseThirds(tick, 2 * n, n), n);
      out[1] = triangleMpsi(params.pmaxMpsi, phaseThirds(tick, 0, n), n);
      out[2] = triangleMpsi(params.pmaxMpsi, phaseThirds(tick, n, n), n);
      return;
    case WaveformKind::kIdle:
    case WaveformKind::kCount:
      break;
  }
  out[0] = out[1] = out[2] = 0;
}

}  // namespace

const char* waveformKindName(WaveformKind kind) {
  const unsigned i = static_cast<unsigned>(kind);
  return i < static_cast<unsigned>(WaveformKind::kCount) ? kKindNames[i] : "unknown";
}

Status validateWaveform(const WaveformParams& params) {
  if (static_cast<uint8_t>(params.kind) >= static_cast<uint8_t>(WaveformKind::kCount)) {
    return Status::kInvalidArgument;
  }
  if (params.periodTicks < kMinPeriodTicks || params.periodTicks > kMaxPeriodTicks) {
    return Status::kInvalidArgument;
  }
  if (params.kind != WaveformKind::kIdle && params.pmaxMpsi == 0) {
    return Status::kInvalidArgument;
  }
  return Status::kOk;
}

Status waveformAt(const WaveformParams& params, uint16_t tick, uint16_t outMpsi[kDrivenSegments]) {
  const Status s = validateWaveform(params);
  if (s != Status::kOk) {
    return s;
  }
  if (tick >= params.periodTicks) {
    return Status::kInvalidArgument;
  }
  compute(params, tick, outMpsi);
  return Status::kOk;
}

WaveformGenerator::WaveformGenerator() : params_{WaveformKind::kIdle, 0, kDefaultPeriodTicks}, tick_(0) {}

Status WaveformGenerator::start(WaveformKind kind, uint16_t pmaxMpsi, uint16_t periodTicks) {
  const WaveformParams params = {kind, pmaxMpsi, periodTicks};
  const Status s = validateWaveform(params);
  if (s != Status::kOk) {
    return s;
  }
  params_ = params;
  tick_ = 0;
  return Status::kOk;
}

void WaveformGenerator::stop() {
  params_.kind = WaveformKind::kIdle;
  tick_ = 0;
}

void WaveformGenerator::next(uint16_t outMpsi[kDrivenSegments]) {
  compute(params_, tick_, outMpsi);
  ++tick_;
  if (tick_ >= params_.periodTicks) {
    tick_ = 0;
  }
}

}  // namespace pneumarc
