// Waveform + regulator bit-identity and cycle counts, run on the AVR under sim_run.c and on the
// PC natively (tests/simavr/waveform_crosscheck.sh builds it both ways and compares).
//
// Prints one line per case of tests/firmware/test_waveform/waveform_digest.h,
//   digest <kind> <pmax_mpsi> <period_ticks> 0x<digest>
// then "done". On the AVR it also prints, per waveform kind at p_max = 10 psi over one period
// of 1000 ticks, the cycles of WaveformGenerator::next() and RegulatorMap::toDacCodes(),
//   cycles <kind> next <min> <mean> <max> toDacCodes <min> <mean> <max>
// measured with Timer1 at the CPU clock (the cost of reading TCNT1 twice is subtracted).
#include <stdint.h>

#include "../firmware/test_waveform/waveform_digest.h"

#if defined(__AVR__)
#include <avr/io.h>

#include "bench_io.h"

namespace {

// sim_run.c's protocol (bench_io.h): a byte written to GPIOR1 goes to stdout, one written to
// GPIOR2 ends the simulation with that exit status.
using bench::putChar;
void end(uint8_t status) { bench::exitWith(status); }
void putStr(const char* s) {
  while (*s != 0) putChar(*s++);
}
void putHex32(uint32_t v) {
  for (int8_t shift = 28; shift >= 0; shift -= 4) putChar("0123456789abcdef"[(v >> shift) & 0xFu]);
}
void putU(uint32_t v) { bench::printU(v); }

struct Cycles {
  uint16_t min;
  uint16_t max;
  uint32_t sum;
};

uint16_t gStampCost = 0;

template <typename F>
void measure(Cycles* c, F f) {
  const uint16_t t0 = TCNT1;
  f();
  const uint16_t t1 = TCNT1;
  const uint16_t d = static_cast<uint16_t>(t1 - t0 - gStampCost);
  if (d < c->min) c->min = d;
  if (d > c->max) c->max = d;
  c->sum += d;
}

void putCycles(const char* what, const Cycles& c, uint16_t n) {
  putStr(what);
  putChar(' ');
  putU(c.min);
  putChar(' ');
  putU(c.sum / n);
  putChar(' ');
  putU(c.max);
}

void printCycles() {
  using pneumarc::WaveformKind;
  TCCR1A = 0;
  TCCR1B = _BV(CS10);  // Timer1 at clk/1 (ATmega328P Table 15-6, ATmega2560 Table 17-6)
  Cycles empty = {0xFFFF, 0, 0};
  measure(&empty, [] {});
  gStampCost = empty.min;
  const WaveformKind kinds[] = {WaveformKind::kIdle, WaveformKind::kAxial, WaveformKind::kCircular,
                                WaveformKind::kTriangular};
  const pneumarc::RegulatorMap regulators;
  const uint16_t kTicks = 1000;
  for (WaveformKind kind : kinds) {
    pneumarc::WaveformGenerator g;
    if (g.start(kind, 10000, kTicks) != pneumarc::Status::kOk) end(1);
    Cycles next = {0xFFFF, 0, 0};
    Cycles dac = {0xFFFF, 0, 0};
    for (uint16_t i = 0; i < kTicks; ++i) {
      uint16_t mpsi[pneumarc::kDrivenSegments];
      pneumarc::DacCommand codes[pneumarc::kRegulatorChannels];
      measure(&next, [&] { g.next(mpsi); });
      measure(&dac, [&] { regulators.toDacCodes(mpsi, codes); });
    }
    putStr("cycles ");
    putStr(pneumarc::waveformKindName(kind));
    putChar(' ');
    putCycles("next", next, kTicks);
    putChar(' ');
    putCycles("toDacCodes", dac, kTicks);
    putChar('\n');
  }
}

}  // namespace

#else
#include <stdio.h>

namespace {
void putStr(const char* s) { fputs(s, stdout); }
void putHex32(uint32_t v) { printf("%08lx", static_cast<unsigned long>(v)); }
void putU(uint32_t v) { printf("%lu", static_cast<unsigned long>(v)); }
}  // namespace
#endif

int main() {
  for (uint8_t i = 0; i < pneumarc::test::kDigestCases; ++i) {
    const pneumarc::test::DigestCase& c = pneumarc::test::kDigestCaseList[i];
    putStr("digest ");
    putStr(pneumarc::waveformKindName(c.kind));
    putStr(" ");
    putU(c.pmaxMpsi);
    putStr(" ");
    putU(c.periodTicks);
    putStr(" 0x");
    putHex32(pneumarc::test::digest(c));
    putStr("\n");
  }
  putStr("done\n");
#if defined(__AVR__)
  printCycles();
  end(0);
#endif
  return 0;
}
