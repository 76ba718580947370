// Waveforms against the paper's Eqs. 4-5 and Table 1 ("Design Axes and Experimental Protocol").
// The reference is computed here from the equations with double std::sin, independently of the
// firmware's sine table; hand-evaluated values of the formulas are written out as fractions of
// p_max. Times are t = k * 10 ms (the 100 Hz tick), T = N * 10 ms.
#include <gtest/gtest.h>
#include <math.h>

#include <algorithm>
#include <cstdio>
#include <vector>

#include "avr_digests.h"
#include "regulator.h"
#include "sine_table.h"
#include "waveform.h"
#include "waveform_digest.h"

using pneumarc::kDrivenSegments;
using pneumarc::Status;
using pneumarc::WaveformGenerator;
using pneumarc::WaveformKind;
using pneumarc::WaveformParams;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kTickS = 0.01;

// Eq. 4: s(t, phi) = p_max/2 (1 + sin(2 pi f t + phi)), f = 1/T.
double sinusoid(double pmax, double t, double periodS, double phi) {
  return pmax / 2 * (1 + std::sin(2 * kPi * t / periodS + phi));
}

// Eq. 5: tri(tau; phi) = p_max [min(3 tau'/T, 2 - 3 tau'/T)]^+, tau' = (tau - phi T/2pi) mod T.
double triangle(double pmax, double t, double periodS, double phi) {
  const double tau = std::fmod(t, periodS);
  double tauPrime = std::fmod(tau - phi * periodS / (2 * kPi), periodS);
  if (tauPrime < 0) tauPrime += periodS;
  const double v = std::min(3 * tauPrime / periodS, 2 - 3 * tauPrime / periodS);
  return pmax * std::max(0.0, v);
}

// Table 1: p_d,2, p_d,3, p_d,4.
struct Reference {
  double mpsi[3];
};

Reference paper(WaveformKind kind, double pmax, double t, double periodS) {
  switch (kind) {
    case WaveformKind::kAxial:
      return {{0, sinusoid(pmax, t, periodS, 0), 0}};
    case WaveformKind::kCircular:
      return {{sinusoid(pmax, t, periodS, 0), sinusoid(pmax, t, periodS, 2 * kPi / 3),
               sinusoid(pmax, t, periodS, 4 * kPi / 3)}};
    case WaveformKind::kTriangular:
      return {{triangle(pmax, t, periodS, 2 * kPi / 3), triangle(pmax, t, periodS, 0),
               triangle(pmax, t, periodS, 4 * kPi / 3)}};
    default:
      return {{0, 0, 0}};
  }
}

// The bound proved in waveform.cpp: one final rounding (0.5 mpsi), plus for the sinusoid the
// sine's error of at most 1.1542/32768 scaled by p_max/2.
double boundMpsi(WaveformKind kind, double pmaxMpsi) {
  return kind == WaveformKind::kTriangular ? 0.5 : 0.5 + pmaxMpsi * 1.1542 / 65536;
}

// Default calibration, written from the formula in shared/calibration.md: 4095 codes over
// 30 psi, no offset, round half up.
// The double reference is good to ~1e-12 relative; ties of the final rounding (an error of
// exactly 0.5 mpsi) may then come out a hair above 0.5.
constexpr double kReferenceSlackMpsi = 1e-6;

int referenceCode(double mpsi) { return static_cast<int>(std::floor(136.5 * mpsi / 1000 + 0.5)); }

int firmwareCode(uint16_t mpsi) { return pneumarc::pressureToDacCode(pneumarc::kDefaultChannelCalibration, mpsi).code; }

const WaveformKind kDriven[] = {WaveformKind::kAxial, WaveformKind::kCircular, WaveformKind::kTriangular};
const uint16_t kPaperPmaxMpsi[] = {5000, 10000};  // p_max in {5, 10} psi

// ---------------------------------------------------------------------------------------------
// Hand-evaluated values of Table 1, as fractions of p_max. N = 1000 (T = 10 s) unless noted.

struct HandCase {
  WaveformKind kind;
  uint16_t periodTicks;
  uint16_t tick;
  double fraction[3];  // p_d,2 / p_max, p_d,3 / p_max, p_d,4 / p_max
};

// sin at the angles used below: sin 45 = 0.707107, sin 60 = 0.866025, sin 15 = 0.258819,
// sin 75 = 0.965926; 2 pi f t = 0.00628319 at t = 9.99 s.
const HandCase kHandCases[] = {
    // axial: (0, s(t,0), 0)
    {WaveformKind::kAxial, 1000, 0, {0, 0.5, 0}},
    {WaveformKind::kAxial, 1000, 125, {0, 0.853553, 0}},  // (1 + sin 45) / 2
    {WaveformKind::kAxial, 1000, 250, {0, 1, 0}},
    {WaveformKind::kAxial, 1000, 500, {0, 0.5, 0}},
    {WaveformKind::kAxial, 1000, 625, {0, 0.146447, 0}},  // (1 - sin 45) / 2
    {WaveformKind::kAxial, 1000, 750, {0, 0, 0}},
    {WaveformKind::kAxial, 1000, 999, {0, 0.496858, 0}},  // (1 - sin 0.36 deg) / 2
    // circular: (s(t,0), s(t,2pi/3), s(t,4pi/3)); angles t*36 deg + 0, 120, 240
    {WaveformKind::kCircular, 1000, 0, {0.5, 0.933013, 0.066987}},
    {WaveformKind::kCircular, 1000, 125, {0.853553, 0.629410, 0.017037}},  // 45, 165, 285 deg
    {WaveformKind::kCircular, 1000, 250, {1, 0.25, 0.25}},                 // 90, 210, 330 deg
    {WaveformKind::kCircular, 1000, 500, {0.5, 0.066987, 0.933013}},       // 180, 300, 60 deg
    {WaveformKind::kCircular, 1000, 625, {0.146447, 0.370590, 0.982963}},  // 225, 345, 105 deg
    {WaveformKind::kCircular, 1000, 750, {0, 0.75, 0.75}},                 // 270, 30, 150 deg
    {WaveformKind::kCircular, 999, 333, {0.933013, 0.066987, 0.5}},        // t = T/3: 120, 240, 0 deg
    // triangular: (tri(tau;2pi/3), tri(tau;0), tri(tau;4pi/3)); tau' = t - T/3, t, t - 2T/3 (mod T)
    {WaveformKind::kTriangular, 1000, 0, {0, 0, 1}},  // tau' = 2T/3, 0, T/3: zero, zero, peak
    {WaveformKind::kTriangular, 1000, 125, {0, 0.375, 0.625}},
    {WaveformKind::kTriangular, 1000, 250, {0, 0.75, 0.25}},
    {WaveformKind::kTriangular, 1000, 333, {0, 0.999, 0.001}},
    {WaveformKind::kTriangular, 1000, 334, {0.002, 0.998, 0}},
    {WaveformKind::kTriangular, 1000, 500, {0.5, 0.5, 0}},
    {WaveformKind::kTriangular, 1000, 625, {0.875, 0.125, 0}},
    {WaveformKind::kTriangular, 1000, 667, {0.999, 0, 0.001}},  // seg 3 just past 2T/3: zero
    {WaveformKind::kTriangular, 1000, 750, {0.75, 0, 0.25}},
    {WaveformKind::kTriangular, 1000, 999, {0.003, 0, 0.997}},
    {WaveformKind::kTriangular, 999, 333, {0, 1, 0}},  // t = T/3: seg 3 at its peak
    {WaveformKind::kTriangular, 999, 666, {1, 0, 0}},  // t = 2T/3: seg 3 reaches zero
    {WaveformKind::kTriangular, 999, 667, {0.996997, 0, 0.003003}},
};

TEST(WaveformPaper, HandEvaluatedValues) {
  for (const HandCase& c : kHandCases) {
    for (uint16_t pmax : kPaperPmaxMpsi) {
      uint16_t out[kDrivenSegments];
      ASSERT_EQ(pneumarc::waveformAt({c.kind, pmax, c.periodTicks}, c.tick, out), Status::kOk);
      for (int seg = 0; seg < 3; ++seg) {
        const double expected = c.fraction[seg] * pmax;
        // The hand values carry 6 decimals: 5e-7 * p_max of their own rounding.
        EXPECT_NEAR(out[seg], expected, boundMpsi(c.kind, pmax) + 5e-7 * pmax)
            << pneumarc::waveformKindName(c.kind) << " N=" << c.periodTicks << " tick=" << c.tick << " pmax=" << pmax
            << " segment " << seg + 2;
        EXPECT_NEAR(firmwareCode(out[seg]), referenceCode(expected), 1);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// The equations at the paper's period, at chosen times.

TEST(WaveformPaper, MatchesEquationsAtChosenTimes) {
  const double times[] = {0, 1.25, 2.5, 3.33, 3.34, 5, 6.25, 6.67, 7.5, 9.99};
  for (WaveformKind kind : kDriven) {
    for (uint16_t pmax : kPaperPmaxMpsi) {
      for (double t : times) {
        const uint16_t tick = static_cast<uint16_t>(std::lround(t / kTickS));
        uint16_t out[kDrivenSegments];
        ASSERT_EQ(pneumarc::waveformAt({kind, pmax, pneumarc::kDefaultPeriodTicks}, tick, out), Status::kOk);
        const Reference ref = paper(kind, pmax, t, 10.0);
        for (int seg = 0; seg < 3; ++seg) {
          EXPECT_NEAR(out[seg], ref.mpsi[seg], boundMpsi(kind, pmax) + kReferenceSlackMpsi)
              << pneumarc::waveformKindName(kind) << " t=" << t << " pmax=" << pmax << " segment " << seg + 2;
          EXPECT_NEAR(firmwareCode(out[seg]), referenceCode(ref.mpsi[seg]), 1);
        }
      }
    }
  }
}

// Where the formula is an exact number of milli-psi, the firmware hits it exactly: the
// sinusoid's extremes and midpoints, the triangle's peak.
TEST(WaveformPaper, ExactAtExtremesAndPeaks) {
  for (uint16_t pmax : kPaperPmaxMpsi) {
    uint16_t out[kDrivenSegments];
    const uint16_t expectedAxial[][2] = {{0, 5000}, {250, 10000}, {500, 5000}, {750, 0}};  // tick, mpsi at 10 psi
    for (const auto& e : expectedAxial) {
      ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kAxial, pmax, 1000}, e[0], out), Status::kOk);
      EXPECT_EQ(out[1], e[1] * (pmax / 1000) / 10) << "tick " << e[0];
    }
    ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kTriangular, pmax, 999}, 333, out), Status::kOk);
    EXPECT_EQ(out[1], pmax);
    ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kTriangular, pmax, 1000}, 0, out), Status::kOk);
    EXPECT_EQ(out[2], pmax);  // segment 4: tau' = T/3 at t = 0
    EXPECT_EQ(out[0], 0);     // segment 2: tau' = 2T/3 at t = 0
  }
}

// ---------------------------------------------------------------------------------------------
// Every tick of whole periods, including periods not divisible by 3 and the extremes.

struct PeriodError {
  double maxMpsi;
  int maxCodes;
};

PeriodError wholePeriodError(WaveformKind kind, uint16_t pmax, uint16_t periodTicks) {
  PeriodError e = {0, 0};
  const double periodS = periodTicks * kTickS;
  for (uint16_t k = 0; k < periodTicks; ++k) {
    uint16_t out[kDrivenSegments];
    EXPECT_EQ(pneumarc::waveformAt({kind, pmax, periodTicks}, k, out), Status::kOk);
    const Reference ref = paper(kind, pmax, k * kTickS, periodS);
    for (int seg = 0; seg < 3; ++seg) {
      e.maxMpsi = std::max(e.maxMpsi, std::fabs(out[seg] - ref.mpsi[seg]));
      e.maxCodes = std::max(e.maxCodes, std::abs(firmwareCode(out[seg]) - referenceCode(ref.mpsi[seg])));
    }
  }
  return e;
}

TEST(WaveformPaper, WholePeriodWithinBound) {
  const uint16_t periods[] = {1000, 999, 1001, 3, 4, 5, 7, 100, 6000, pneumarc::kMaxPeriodTicks};
  const uint16_t pmaxes[] = {5000, 10000, 1, 12000, 65535};
  for (WaveformKind kind : kDriven) {
    for (uint16_t pmax : pmaxes) {
      double worst = 0;
      for (uint16_t n : periods) {
        const PeriodError e = wholePeriodError(kind, pmax, n);
        EXPECT_LE(e.maxMpsi, boundMpsi(kind, pmax) + kReferenceSlackMpsi)
            << pneumarc::waveformKindName(kind) << " pmax=" << pmax << " N=" << n;
        if (pmax <= 12000) {  // within the default calibration's 12 psi cap
          EXPECT_LE(e.maxCodes, 1) << pneumarc::waveformKindName(kind) << " pmax=" << pmax << " N=" << n;
        }
        worst = std::max(worst, e.maxMpsi);
      }
      std::printf("[ measured ] %-10s p_max %5u mpsi: max |error| %.4f mpsi (bound %.4f) over %u periods\n",
                  pneumarc::waveformKindName(kind), pmax, worst, boundMpsi(kind, pmax),
                  static_cast<unsigned>(sizeof(periods) / sizeof(periods[0])));
    }
  }
}

TEST(WaveformPaper, AxialDrivesOnlySegment3AndIdleIsZero) {
  for (uint16_t pmax : kPaperPmaxMpsi) {
    uint16_t maxSeg3 = 0;
    for (uint16_t k = 0; k < 1000; ++k) {
      uint16_t out[kDrivenSegments];
      ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kAxial, pmax, 1000}, k, out), Status::kOk);
      EXPECT_EQ(out[0], 0);
      EXPECT_EQ(out[2], 0);
      maxSeg3 = std::max(maxSeg3, out[1]);
      ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kIdle, pmax, 1000}, k, out), Status::kOk);
      EXPECT_EQ(out[0], 0);
      EXPECT_EQ(out[1], 0);
      EXPECT_EQ(out[2], 0);
    }
    EXPECT_EQ(maxSeg3, pmax);
  }
}

// With N divisible by 3 the 120 degree offsets are whole ticks: segment 3 of the circular set
// leads segment 2 by N/3 ticks and segment 4 by 2N/3; the triangle's segments lag likewise.
TEST(WaveformPhase, OffsetsAreExactThirdsOfThePeriod) {
  const uint16_t n = 999;
  std::vector<uint16_t> seg[3];
  std::vector<uint16_t> tri[3];
  for (uint16_t k = 0; k < n; ++k) {
    uint16_t out[kDrivenSegments];
    ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kCircular, 10000, n}, k, out), Status::kOk);
    for (int i = 0; i < 3; ++i) seg[i].push_back(out[i]);
    ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kTriangular, 10000, n}, k, out), Status::kOk);
    for (int i = 0; i < 3; ++i) tri[i].push_back(out[i]);
  }
  for (uint16_t k = 0; k < n; ++k) {
    EXPECT_EQ(seg[1][k], seg[0][(k + n / 3) % n]) << k;      // s(t, 2pi/3) = s(t + T/3, 0)
    EXPECT_EQ(seg[2][k], seg[0][(k + 2 * n / 3) % n]) << k;  // s(t, 4pi/3) = s(t + 2T/3, 0)
    EXPECT_EQ(tri[0][k], tri[1][(k + 2 * n / 3) % n]) << k;  // tri(t; 2pi/3) = tri(t - T/3; 0)
    EXPECT_EQ(tri[2][k], tri[1][(k + n / 3) % n]) << k;      // tri(t; 4pi/3) = tri(t - 2T/3; 0)
  }
}

// ---------------------------------------------------------------------------------------------
// Validation.

TEST(WaveformValidate, RejectsBadParameters) {
  const WaveformParams bad[] = {
      {WaveformKind::kCircular, 10000, 2},            // period below 3
      {WaveformKind::kCircular, 10000, 0},            //
      {WaveformKind::kCircular, 10000, 21846},        // 3N > 65535
      {WaveformKind::kAxial, 0, 1000},                // p_max = 0
      {WaveformKind::kTriangular, 0, 1000},           //
      {WaveformKind::kCount, 10000, 1000},            // unknown kind
      {static_cast<WaveformKind>(200), 10000, 1000},  //
      {WaveformKind::kIdle, 0, 2},                    // idle checks the period
  };
  for (const WaveformParams& p : bad) {
    EXPECT_EQ(pneumarc::validateWaveform(p), Status::kInvalidArgument)
        << static_cast<int>(p.kind) << " " << p.pmaxMpsi << " " << p.periodTicks;
    uint16_t out[kDrivenSegments] = {111, 222, 333};
    EXPECT_EQ(pneumarc::waveformAt(p, 0, out), Status::kInvalidArgument);
    EXPECT_EQ(out[0], 111);
    EXPECT_EQ(out[1], 222);
    EXPECT_EQ(out[2], 333);
  }
  EXPECT_EQ(pneumarc::validateWaveform({WaveformKind::kIdle, 0, 1000}), Status::kOk);
  EXPECT_EQ(pneumarc::validateWaveform({WaveformKind::kCircular, 1, 3}), Status::kOk);
  EXPECT_EQ(pneumarc::validateWaveform({WaveformKind::kCircular, 65535, 21845}), Status::kOk);
}

TEST(WaveformValidate, RejectsTickOutsideThePeriod) {
  uint16_t out[kDrivenSegments] = {7, 7, 7};
  EXPECT_EQ(pneumarc::waveformAt({WaveformKind::kAxial, 10000, 1000}, 1000, out), Status::kInvalidArgument);
  EXPECT_EQ(out[1], 7);
  EXPECT_EQ(pneumarc::waveformAt({WaveformKind::kAxial, 10000, 1000}, 999, out), Status::kOk);
}

TEST(WaveformKindName, EveryKindHasItsName) {
  EXPECT_STREQ(pneumarc::waveformKindName(WaveformKind::kIdle), "idle");
  EXPECT_STREQ(pneumarc::waveformKindName(WaveformKind::kAxial), "axial");
  EXPECT_STREQ(pneumarc::waveformKindName(WaveformKind::kCircular), "circular");
  EXPECT_STREQ(pneumarc::waveformKindName(WaveformKind::kTriangular), "triangular");
  EXPECT_STREQ(pneumarc::waveformKindName(WaveformKind::kCount), "unknown");
}

// ---------------------------------------------------------------------------------------------
// The generator the firmware calls once per tick.

TEST(WaveformGenerator, StartsIdle) {
  WaveformGenerator g;
  uint16_t out[kDrivenSegments] = {1, 1, 1};
  g.next(out);
  EXPECT_EQ(g.params().kind, WaveformKind::kIdle);
  EXPECT_EQ(out[0] + out[1] + out[2], 0);
}

TEST(WaveformGenerator, NextFollowsThePureFunctionAcrossWraps) {
  for (uint16_t n : {1000, 1001, 3}) {
    WaveformGenerator g;
    ASSERT_EQ(g.start(WaveformKind::kCircular, 10000, n), Status::kOk);
    for (uint32_t i = 0; i < 3u * n + 2; ++i) {
      const uint16_t k = static_cast<uint16_t>(i % n);
      EXPECT_EQ(g.tick(), k);
      uint16_t expected[kDrivenSegments];
      ASSERT_EQ(pneumarc::waveformAt({WaveformKind::kCircular, 10000, n}, k, expected), Status::kOk);
      uint16_t out[kDrivenSegments];
      g.next(out);
      ASSERT_EQ(out[0], expected[0]) << i;
      ASSERT_EQ(out[1], expected[1]) << i;
      ASSERT_EQ(out[2], expected[2]) << i;
    }
  }
}

TEST(WaveformGenerator, DefaultPeriodIsThePapers) {
  WaveformGenerator g;
  ASSERT_EQ(g.start(WaveformKind::kAxial, 10000), Status::kOk);
  EXPECT_EQ(g.params().periodTicks, 1000);
  uint16_t out[kDrivenSegments];
  for (int i = 0; i <= 250; ++i) g.next(out);  // tick 250 = 2.5 s = T/4: the sine's crest
  EXPECT_EQ(out[1], 10000);
}

TEST(WaveformGenerator, RejectedStartKeepsTheRunningWaveform) {
  WaveformGenerator g;
  ASSERT_EQ(g.start(WaveformKind::kTriangular, 5000, 999), Status::kOk);
  uint16_t out[kDrivenSegments];
  for (int i = 0; i < 10; ++i) g.next(out);
  EXPECT_EQ(g.start(WaveformKind::kCircular, 0, 1000), Status::kInvalidArgument);
  EXPECT_EQ(g.start(WaveformKind::kCircular, 5000, 2), Status::kInvalidArgument);
  EXPECT_EQ(g.params().kind, WaveformKind::kTriangular);
  EXPECT_EQ(g.params().pmaxMpsi, 5000);
  EXPECT_EQ(g.params().periodTicks, 999);
  EXPECT_EQ(g.tick(), 10);
}

TEST(WaveformGenerator, StartRestartsAtTickZeroAndStopGivesZeros) {
  WaveformGenerator g;
  ASSERT_EQ(g.start(WaveformKind::kCircular, 10000), Status::kOk);
  uint16_t out[kDrivenSegments];
  for (int i = 0; i < 123; ++i) g.next(out);
  ASSERT_EQ(g.start(WaveformKind::kAxial, 10000), Status::kOk);
  EXPECT_EQ(g.tick(), 0);
  g.next(out);
  EXPECT_EQ(out[1], 5000);  // s(0, 0) = p_max / 2
  g.stop();
  for (int i = 0; i < 2000; ++i) {
    g.next(out);
    ASSERT_EQ(out[0], 0);
    ASSERT_EQ(out[1], 0);
    ASSERT_EQ(out[2], 0);
  }
}

// ---------------------------------------------------------------------------------------------
// The generated table, against std::sin.

TEST(SineTable, EntriesAreRoundedSine) {
  namespace st = pneumarc::sine_table;
  ASSERT_EQ(st::kEntries, st::kQuarterIntervals + 1);
  EXPECT_EQ(st::kQuarter[0], 0);
  EXPECT_EQ(st::kQuarter[st::kQuarterIntervals], st::kFullScale);
  int maxStep = 0;
  for (int i = 0; i < st::kEntries; ++i) {
    const double exact = st::kFullScale * std::sin(kPi / 2 * i / st::kQuarterIntervals);
    EXPECT_LE(std::fabs(st::kQuarter[i] - exact), 0.5) << i;
    if (i > 0) {
      EXPECT_GE(st::kQuarter[i], st::kQuarter[i - 1]) << i;
      maxStep = std::max(maxStep, st::kQuarter[i] - st::kQuarter[i - 1]);
    }
  }
  EXPECT_EQ(maxStep, st::kMaxStep);
}

// ---------------------------------------------------------------------------------------------
// Bit-identity with the AVR. avr_digests.h was recorded by tests/simavr/waveform_crosscheck.sh,
// which runs waveform_digest.h on the atmega328p and the atmega2560 under simavr (avr-gcc 5.4
// -Os) and on the PC, and requires all three to agree; here the PC build is checked against it.

TEST(WaveformCrossPlatform, DigestsMatchTheAvrBuild) {
  for (uint8_t i = 0; i < pneumarc::test::kDigestCases; ++i) {
    const pneumarc::test::DigestCase& c = pneumarc::test::kDigestCaseList[i];
    EXPECT_EQ(pneumarc::test::digest(c), pneumarc::test::kAvrDigests[i])
        << pneumarc::waveformKindName(c.kind) << " pmax=" << c.pmaxMpsi << " N=" << c.periodTicks;
  }
}

}  // namespace

#include "../gtest_main.inc"
