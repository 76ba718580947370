// The firmware side of sim_run.c's bench protocol, for bench programs run under simavr:
// cycle markers on GPIOR0, a console on GPIOR1, the exit status on GPIOR2 (these registers
// sit at the same data addresses on the atmega328p and the atmega2560). Plain avr-libc.
#pragma once

#include <avr/io.h>
#include <avr/pgmspace.h>
#include <stdint.h>

namespace bench {

enum Marker : uint8_t {
  kMarkStart = 1,      // start a measurement
  kMarkStop = 2,       // stop; the harness prints the cycles since the start
  kMarkCalibrate = 3,  // stop; the harness keeps the figure as the markers' own cost
  kMarkLatch = 4,      // stop; the harness keeps the figure for latched() to read back
};

inline void mark(Marker m) {
  asm volatile("" ::: "memory");
  GPIOR0 = m;
  asm volatile("" ::: "memory");
}

// The cycles of the last kMarkStart..kMarkLatch interval, less the markers' own cost.
inline uint32_t latched() {
  uint32_t v = 0;
  for (uint8_t i = 0; i < 4; ++i) v |= static_cast<uint32_t>(GPIOR0) << (8 * i);
  return v;
}

// Ends the simulation with `status` (0 = success).
inline void exitWith(uint8_t status) {
  GPIOR2 = status;
  for (;;) {
  }
}

inline void putChar(char c) { GPIOR1 = static_cast<uint8_t>(c); }

inline void print(const char* flashText) {
  for (char c; (c = static_cast<char>(pgm_read_byte(flashText))) != 0; ++flashText) putChar(c);
}

inline void printU(uint32_t v) {
  char buf[10];
  uint8_t n = 0;
  do {
    buf[n++] = static_cast<char>('0' + v % 10);
    v /= 10;
  } while (v != 0);
  while (n > 0) putChar(buf[--n]);
}

}  // namespace bench

#define BENCH_P(text) ::bench::print(PSTR(text))
