// Cycle benchmark and correctness check of the readout on AVR, run under simavr (sim_run.c):
// tests/simavr/readout_exact.sh judges its verdict, tools/simavr/bench.sh prints its cycles.
// One program for both, because the figures depend on what the compiler inlines in this
// translation unit (Readout::push has other callers here). Plain avr-libc, no Arduino core.
// Talks to the harness through three general-purpose I/O registers that exist at the same
// address on the atmega328p and the atmega2560:
//   GPIOR0  cycle marker: 1 = start, 2 = stop and print the cycles, 3 = stop and calibrate
//   GPIOR1  console: one character per write
//   GPIOR2  exit status: the harness stops the simulation on the first write
//
// Correctness: kernel cases run pneumarcReadoutDotAvr on samples filled from a seeded xorshift32
// stream and weights in flash (on AVR a model's weights are in program memory, readout.h), and
// compare with the int64 that the Python reference computed (bench_vectors.h, made by
// gen_bench_vectors.py, which also writes the weight arrays); round cases do the same for
// pneumarcRoundShiftAvr at every rounding edge of shifts 0..30; readout cases run
// Readout<L>::update() tick by tick against the reference's theta, warming and saturated
// flags; cross-check cases compare both AVR routines with the portable C versions compiled
// by avr-gcc, on random inputs (weights from a flash pool, one row per value mode, at a random
// offset).
// Prints `N passed, N failed` and exits 0 only when nothing failed.
//
// Fill rule (shared with gen_bench_vectors.py): one xorshift32 output x per element, drawn
// whatever the mode; element j of a sample array is VALUE_MODES[mode](j, x); raw tick t, pouch p
// is RAW_MODES[mode](t, x), five pouches per tick. The generator fills the weight arrays by the
// same rule.
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <stdint.h>
#include <string.h>

#include "bench_io.h"
#include "readout.h"

#if RAMEND > 0x1000
#define PNEUMARC_BENCH_BIG 1
#else
#define PNEUMARC_BENCH_BIG 0
#endif
#include "bench_vectors.h"

using pneumarc::kMaxSensors;
using pneumarc::Readout;
using pneumarc::ReadoutModel;
using pneumarc::ReadoutResult;
using pneumarc::Status;

namespace {

#if PNEUMARC_BENCH_BIG
constexpr uint16_t kSamplesCap = 512;
#else
constexpr uint16_t kSamplesCap = 300;  // atmega328p: 2 KB of RAM in all
#endif
// The cross-check and the cycle figures take up to 5 x 20 weights from one pool row.
static_assert(kWeightPoolTerms >= 5 * 20, "weight pool too small for the 5x20 shapes");

int16_t gSamples[kSamplesCap];
uint16_t gPassed = 0;
uint16_t gFailed = 0;

// ---- harness I/O -----------------------------------------------------------------------------

using bench::kMarkCalibrate;
using bench::kMarkStart;
using bench::kMarkStop;
using bench::mark;
using bench::print;
using bench::printU;
using bench::putChar;
#define P(text) BENCH_P(text)

void printI(int32_t v) {
  if (v < 0) {
    putChar('-');
    printU(static_cast<uint32_t>(-(v + 1)) + 1);
  } else {
    printU(static_cast<uint32_t>(v));
  }
}

void printHex64(int64_t v) {
  P("0x");
  for (int8_t shift = 60; shift >= 0; shift -= 4)
    putChar("0123456789abcdef"[(static_cast<uint64_t>(v) >> shift) & 0xF]);
}

// ---- the fill rule ---------------------------------------------------------------------------

struct XorShift32 {
  uint32_t x;
  uint32_t next() {
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return x;
  }
};

int16_t valueFor(uint8_t mode, uint16_t j, uint32_t x) {
  static const int16_t kExtremes[4] = {-32768, -32767, 0, 32767};
  switch (mode) {
    case 0:
      return static_cast<int16_t>(x >> 16);
    case 1:
      return (j & 1) ? -32767 : 32767;
    case 2:
      return 32767;
    case 3:
      return -32767;
    case 4:
      return -32768;
    case 5:
      return kExtremes[x >> 30];
    default:
      return static_cast<int16_t>(static_cast<int16_t>(x >> 22) - 512);
  }
}

int16_t rawFor(uint8_t mode, uint8_t tick, uint32_t x) {
  static const int16_t kExtremes[4] = {-32768, -1, 0, 32767};
  switch (mode) {
    case 0:
      return static_cast<int16_t>(x >> 16);
    case 1:
      return (tick & 1) ? 32767 : -32768;
    case 2:
      return static_cast<int16_t>(2667 + static_cast<int16_t>(x >> 19));
    default:
      return kExtremes[x >> 30];
  }
}

void fill(int16_t* dst, uint16_t n, uint8_t mode, uint32_t seed) {
  XorShift32 g = {seed};
  for (uint16_t j = 0; j < n; ++j) dst[j] = valueFor(mode, j, g.next());
}

void rawTick(XorShift32* g, uint8_t mode, uint8_t tick, int16_t (&raw)[kMaxSensors]) {
  for (uint8_t p = 0; p < kMaxSensors; ++p) raw[p] = rawFor(mode, tick, g->next());
}

void verdict(bool ok) {
  if (ok) {
    ++gPassed;
  } else {
    ++gFailed;
  }
}

// ---- correctness -----------------------------------------------------------------------------

bool runKernelCase(const KernelCase* flashCase) {
  KernelCase c;
  memcpy_P(&c, flashCase, sizeof c);
  fill(gSamples, static_cast<uint16_t>(c.rows) * c.stride, c.dMode, c.dSeed);
  const int64_t got = pneumarc::pneumarcReadoutDotAvr(c.weights, gSamples, c.rows, c.lags, c.stride);
  if (got == c.expected) return true;
  P("FAIL kernel ");
  printU(c.rows);
  putChar('x');
  printU(c.lags);
  P(" stride ");
  printU(c.stride);
  P(" modes ");
  printU(c.wMode);
  putChar('/');
  printU(c.dMode);
  P(": got ");
  printHex64(got);
  P(", expected ");
  printHex64(c.expected);
  putChar('\n');
  return false;
}

template <uint8_t kLags>
bool runReadoutCase(const ReadoutCase& c) {
  Readout<kLags> r;
  const ReadoutModel model = {c.sensorCount, kLags, c.sensors, c.centres, c.weights, c.bias, c.shift};
  if (r.configure(model) != Status::kOk) {
    P("FAIL readout configure\n");
    return false;
  }
  XorShift32 g = {c.rawSeed};
  bool ok = true;
  for (uint8_t t = 0; t < c.ticks; ++t) {
    int16_t raw[kMaxSensors];
    rawTick(&g, c.rawMode, t, raw);
    ReadoutResult out = {};
    if (r.update(raw, &out) != Status::kOk) return false;
    const int32_t theta = static_cast<int32_t>(pgm_read_dword(&kReadoutTheta[c.first + t]));
    const uint8_t flags = pgm_read_byte(&kReadoutFlags[c.first + t]);
    const uint8_t gotFlags = static_cast<uint8_t>((out.warming ? 1 : 0) | (out.saturated ? 2 : 0));
    if (out.thetaMdeg != theta || gotFlags != flags) {
      P("FAIL readout '");
      print(c.name);
      P("' tick ");
      printU(t + 1u);
      P(": got ");
      printI(out.thetaMdeg);
      P(" flags ");
      printU(gotFlags);
      P(", expected ");
      printI(theta);
      P(" flags ");
      printU(flags);
      putChar('\n');
      ok = false;
    }
  }
  return ok;
}

bool runReadoutCase(const ReadoutCase* flashCase) {
  ReadoutCase c;
  memcpy_P(&c, flashCase, sizeof c);
  if (c.lags == 20) return runReadoutCase<20>(c);
  if (c.lags == 10) return runReadoutCase<10>(c);
  P("FAIL readout: no Readout<L> for this L\n");
  return false;
}

bool runRoundCase(const RoundCase* flashCase) {
  RoundCase c;
  memcpy_P(&c, flashCase, sizeof c);
  const int64_t got = pneumarc::pneumarcRoundShiftAvr(c.y, c.shift);
  if (got == c.expected) return true;
  P("FAIL round-shift ");
  printHex64(c.y);
  P(" >> ");
  printU(c.shift);
  P(": got ");
  printHex64(got);
  P(", expected ");
  printHex64(c.expected);
  putChar('\n');
  return false;
}

// The AVR round-shift against the portable C one for random y, |y| < 2^62, every shift 0..30.
void crossCheckRoundShift(uint16_t trials) {
  XorShift32 g = {0x5EED5EEDu};
  uint16_t failed = 0;
  for (uint16_t i = 0; i < trials; ++i) {
    const uint8_t shift = static_cast<uint8_t>(i % 31);
    const int64_t y = static_cast<int64_t>((static_cast<uint64_t>(g.next()) << 32) | g.next()) >> (2 + g.next() % 40);
    if (pneumarc::pneumarcRoundShiftAvr(y, shift) != pneumarc::readoutRoundShiftPortable(y, shift)) {
      ++failed;
      P("FAIL round-shift cross-check ");
      printHex64(y);
      P(" >> ");
      printU(shift);
      putChar('\n');
    }
  }
  P("cross-check AVR round-shift vs portable C: ");
  printU(trials - failed);
  P(" of ");
  printU(trials);
  P(" equal\n");
  gPassed = static_cast<uint16_t>(gPassed + trials - failed);
  gFailed = static_cast<uint16_t>(gFailed + failed);
}

// The AVR kernel against the portable C one on random shapes, values and strides, both reading
// the same flash weights.
void crossCheck(uint16_t trials) {
  XorShift32 g = {0xC0FFEE11u};
  uint16_t failed = 0;
  for (uint16_t i = 0; i < trials; ++i) {
    const uint8_t rows = static_cast<uint8_t>(1 + g.next() % 5);
    const uint8_t lags = static_cast<uint8_t>(1 + g.next() % 20);
    const uint8_t stride = static_cast<uint8_t>(lags + g.next() % (lags + 1));
    const uint16_t terms = static_cast<uint16_t>(rows) * lags;
    const uint8_t wMode = static_cast<uint8_t>(g.next() % 7);
    const int16_t* weights = &kWeightPool[wMode][g.next() % (kWeightPoolTerms - terms + 1)];
    fill(gSamples, static_cast<uint16_t>(rows) * stride, static_cast<uint8_t>(g.next() % 7), g.next() | 1);
    const int64_t got = pneumarc::pneumarcReadoutDotAvr(weights, gSamples, rows, lags, stride);
    const int64_t expected = pneumarc::readoutDotPortable(weights, gSamples, rows, lags, stride);
    if (got != expected) {
      ++failed;
      P("FAIL cross-check ");
      printU(i);
      putChar('\n');
    }
  }
  P("cross-check AVR kernel vs portable C: ");
  printU(trials - failed);
  P(" of ");
  printU(trials);
  P(" equal\n");
  gPassed = static_cast<uint16_t>(gPassed + trials - failed);
  gFailed = static_cast<uint16_t>(gFailed + failed);
}

// ---- cycles ----------------------------------------------------------------------------------

// Each measured call goes through a non-inlined function so that nothing moves across the
// markers; the figures include the call and return.
template <uint8_t kLags>
__attribute__((noinline)) Status timedPush(Readout<kLags>* r, const int16_t (&raw)[kMaxSensors]) {
  return r->push(raw);
}

template <uint8_t kLags>
__attribute__((noinline)) Status timedEstimate(const Readout<kLags>* r, ReadoutResult* out) {
  return r->estimate(out);
}

__attribute__((noinline)) int64_t timedPortable(const int16_t* w, const int16_t* d, uint8_t rows, uint8_t lags,
                                                uint8_t stride) {
  return pneumarc::readoutDotPortable(w, d, rows, lags, stride);
}

volatile int64_t gSink;

void label(const char* flashCase, const char* flashWhat) {
  P("cycles ");
  print(flashCase);
  putChar(' ');
  print(flashWhat);
  putChar(' ');
}

// The rounding shift is the only data-dependent part of the cost (the kernel has no data
// branches): shift 16 is typical, shift 24 the slowest (two byte moves and seven bit shifts).
template <uint8_t kLags>
void benchCase(const char* flashCase, uint8_t sensorCount, const uint8_t* sensors, uint8_t shift = 16) {
  static const int16_t kCentres[kMaxSensors] = {2667, 2667, 2667, 2667, 2667};
  Readout<kLags> r;
  const int16_t* weights = kWeightPool[0];  // uniform int16, in flash
  const ReadoutModel model = {sensorCount, kLags, sensors, kCentres, weights, 1000, shift};
  if (r.configure(model) != Status::kOk) {
    P("FAIL bench configure\n");
    ++gFailed;
    return;
  }
  XorShift32 g = {0xBEEFu};
  int16_t raw[kMaxSensors];
  for (uint8_t t = 0; t < 2 * kLags + 3; ++t) {
    rawTick(&g, 0, t, raw);
    if (r.push(raw) != Status::kOk) ++gFailed;
  }
  ReadoutResult out;
  label(flashCase, PSTR("push"));
  mark(kMarkStart);
  Status s = timedPush(&r, raw);
  mark(kMarkStop);
  label(flashCase, PSTR("estimate"));
  mark(kMarkStart);
  s = timedEstimate(&r, &out);
  mark(kMarkStop);
  const int16_t* window = r.history().window(0);
  const uint8_t stride = Readout<kLags>::History::kRowStride;
  label(flashCase, PSTR("kernel"));
  mark(kMarkStart);
  int64_t acc = pneumarc::pneumarcReadoutDotAvr(weights, window, sensorCount, kLags, stride);
  mark(kMarkStop);
  gSink = acc;
  label(flashCase, PSTR("portable_c"));
  mark(kMarkStart);
  acc = timedPortable(weights, window, sensorCount, kLags, stride);
  mark(kMarkStop);
  gSink = acc;
  (void)s;
}

}  // namespace

int main() {
  mark(kMarkStart);
  mark(kMarkCalibrate);  // the cost of the markers themselves, subtracted from every figure

  static const uint8_t kAll[] = {0, 1, 2, 3, 4};
  static const uint8_t kOne[] = {0};
  static const uint8_t kThree[] = {1, 2, 4};
  benchCase<20>(PSTR("5x20"), 5, kAll);
  benchCase<20>(PSTR("3x20"), 3, kThree);
  benchCase<20>(PSTR("1x20"), 1, kOne);
  benchCase<10>(PSTR("5x10"), 5, kAll);
  benchCase<20>(PSTR("5x20,shift24"), 5, kAll, 24);

  for (const KernelCase& c : kKernelCases) verdict(runKernelCase(&c));
#if PNEUMARC_BENCH_BIG
  for (const KernelCase& c : kBigKernelCases) verdict(runKernelCase(&c));
#endif
  for (const RoundCase& c : kRoundCases) verdict(runRoundCase(&c));
  for (const ReadoutCase& c : kReadoutCases) verdict(runReadoutCase(&c));
  crossCheck(200);
  crossCheckRoundShift(310);

  printU(gPassed);
  P(" passed, ");
  printU(gFailed);
  P(" failed\n");
  GPIOR2 = gFailed == 0 ? 0 : 1;
  for (;;) {
  }
}
