// A digest of everything the firmware computes per tick for a waveform (the milli-psi of
// segments 2-4 and their DAC codes under the default calibration), over one period plus a
// few ticks past the wrap. Built for the PC (test_waveform.cpp) and for the AVR under simavr
// (tests/simavr/waveform_crosscheck_main.cpp), so that the two can be compared.
#pragma once

#include <stdint.h>

#include "regulator.h"
#include "waveform.h"

namespace pneumarc {
namespace test {

struct DigestCase {
  WaveformKind kind;
  uint16_t pmaxMpsi;
  uint16_t periodTicks;
};

// The paper's trials at both p_max, a period not divisible by 3, and the arithmetic's extremes.
constexpr uint8_t kDigestCases = 12;
const DigestCase kDigestCaseList[kDigestCases] = {
    {WaveformKind::kAxial, 5000, 1000},      {WaveformKind::kAxial, 10000, 1000},
    {WaveformKind::kCircular, 5000, 1000},   {WaveformKind::kCircular, 10000, 1000},
    {WaveformKind::kTriangular, 5000, 1000}, {WaveformKind::kTriangular, 10000, 1000},
    {WaveformKind::kCircular, 10000, 1001},  {WaveformKind::kTriangular, 10000, 1001},
    {WaveformKind::kCircular, 65535, 21845}, {WaveformKind::kTriangular, 65535, 21845},
    {WaveformKind::kCircular, 1, 3},         {WaveformKind::kIdle, 0, 1000},
};

constexpr uint16_t kDigestExtraTicks = 7;  // past the end of the period, to cover the wrap

// FNV-1a, 32 bits: a few lines, no table, the same on every platform.
inline uint32_t fnv1a(uint32_t h, uint16_t v) {
  h = (h ^ static_cast<uint8_t>(v & 0xFFu)) * 16777619u;
  h = (h ^ static_cast<uint8_t>(v >> 8)) * 16777619u;
  return h;
}

inline uint32_t digest(const DigestCase& c) {
  WaveformGenerator g;
  if (g.start(c.kind, c.pmaxMpsi, c.periodTicks) != Status::kOk) {
    return 0;
  }
  const RegulatorMap regulators;
  uint32_t h = 2166136261u;
  const uint32_t ticks = static_cast<uint32_t>(c.periodTicks) + kDigestExtraTicks;
  for (uint32_t i = 0; i < ticks; ++i) {
    uint16_t mpsi[kDrivenSegments];
    g.next(mpsi);
    DacCommand dac[kRegulatorChannels];
    regulators.toDacCodes(mpsi, dac);
    for (uint8_t s = 0; s < kDrivenSegments; ++s) {
      h = fnv1a(h, mpsi[s]);
      h = fnv1a(h, static_cast<uint16_t>(dac[s].code | (dac[s].clamped ? 0x8000u : 0u)));
    }
  }
  return h;
}

}  // namespace test
}  // namespace pneumarc
