// Mirrored ring buffer and integer readout (weights format v2, shared/readout_format.md).
// Expected values are worked out by hand in the comments, or computed here with plain int64,
// __int128 and long double arithmetic written independently of readout.cpp.
#include <gtest/gtest.h>
#include <stdint.h>
#include <string.h>

#include <random>

#include "readout.h"
#include "readout_weights.h"
#include "sample_history.h"

using pneumarc::kMaxSensors;
using pneumarc::Readout;
using pneumarc::ReadoutModel;
using pneumarc::ReadoutResult;
using pneumarc::SampleHistory;
using pneumarc::Status;

namespace {

constexpr int64_t kInt32Max = 2147483647;
constexpr int64_t kInt32Min = -2147483648LL;

template <uint8_t kChannels, uint8_t kLags>
void pushOne(SampleHistory<kChannels, kLags>* h, int16_t v) {
  int16_t s[kChannels];
  for (uint8_t c = 0; c < kChannels; ++c) s[c] = static_cast<int16_t>(v + 100 * c);
  h->push(s, kChannels);
}

template <uint8_t kLags>
ReadoutResult tick(Readout<kLags>* r, const int16_t (&raw)[kMaxSensors]) {
  ReadoutResult out = {0x5A5A5A5A, false, true};
  EXPECT_EQ(r->update(raw, &out), Status::kOk);
  return out;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// SampleHistory

TEST(SampleHistory, StartsEmptyWithZeroWindows) {
  SampleHistory<2, 4> h;
  EXPECT_EQ(h.filled(), 0);
  EXPECT_FALSE(h.warm());
  for (uint8_t c = 0; c < 2; ++c) {
    for (uint8_t k = 0; k < 4; ++k) EXPECT_EQ(h.window(c)[k], 0);
  }
}

TEST(SampleHistory, WindowsAreNewestFirstAcrossManyWraps) {
  // L = 4; push 1, 2, ..., 11 (channel 1 gets +100). After push n the window must read
  // n, n-1, n-2, n-3, with 0 for pushes that never happened.
  SampleHistory<2, 4> h;
  pushOne(&h, 1);
  EXPECT_EQ(h.window(0)[0], 1);
  EXPECT_EQ(h.window(0)[1], 0);
  EXPECT_EQ(h.window(0)[3], 0);
  EXPECT_EQ(h.window(1)[0], 101);
  pushOne(&h, 2);
  pushOne(&h, 3);
  {
    const int16_t expected[4] = {3, 2, 1, 0};
    EXPECT_EQ(memcmp(h.window(0), expected, sizeof expected), 0);
  }
  for (int16_t v = 4; v <= 11; ++v) pushOne(&h, v);  // 11 pushes > 2L: the buffer wrapped twice
  const int16_t expected0[4] = {11, 10, 9, 8};
  const int16_t expected1[4] = {111, 110, 109, 108};
  EXPECT_EQ(memcmp(h.window(0), expected0, sizeof expected0), 0);
  EXPECT_EQ(memcmp(h.window(1), expected1, sizeof expected1), 0);
}

TEST(SampleHistory, EveryWindowIsContiguousAndInOrderAtEveryPosition) {
  constexpr uint8_t kLags = 5;
  SampleHistory<3, kLags> h;
  for (int16_t n = 1; n <= 3 * kLags + 2; ++n) {
    pushOne(&h, n);
    for (uint8_t c = 0; c < 3; ++c) {
      const int16_t* w = h.window(c);
      for (uint8_t k = 0; k < kLags; ++k) {
        const int16_t pushed = static_cast<int16_t>(n - k);
        const int16_t expected = pushed >= 1 ? static_cast<int16_t>(pushed + 100 * c) : 0;
        EXPECT_EQ(w[k], expected) << "push " << n << " channel " << int(c) << " lag " << int(k);
      }
      if (c > 0) {
        EXPECT_EQ(w, h.window(c - 1) + decltype(h)::kRowStride);  // what the kernel relies on
      }
    }
  }
}

TEST(SampleHistory, WarmAfterExactlyLPushesAndClearStartsOver) {
  SampleHistory<1, 3> h;
  pushOne(&h, 7);
  EXPECT_EQ(h.filled(), 1);
  EXPECT_FALSE(h.warm());
  pushOne(&h, 8);
  EXPECT_FALSE(h.warm());
  pushOne(&h, 9);
  EXPECT_EQ(h.filled(), 3);
  EXPECT_TRUE(h.warm());
  pushOne(&h, 10);
  EXPECT_EQ(h.filled(), 3);
  EXPECT_TRUE(h.warm());
  h.clear();
  EXPECT_EQ(h.filled(), 0);
  EXPECT_FALSE(h.warm());
  EXPECT_EQ(h.window(0)[0], 0);
  EXPECT_EQ(h.window(0)[2], 0);
}

TEST(SampleHistory, PushLeavesInactiveChannelsAlone) {
  SampleHistory<3, 2> h;
  const int16_t s[3] = {5, 6, 7};
  h.push(s, 1);
  EXPECT_EQ(h.window(0)[0], 5);
  EXPECT_EQ(h.window(1)[0], 0);
  EXPECT_EQ(h.window(2)[0], 0);
}

// ---------------------------------------------------------------------------------------------
// Centring and clamping

TEST(Centre, NegativeRawCountsClampToZero) {
  struct Case {
    int16_t raw, centre, expected;
  } const cases[] = {
      {-5, 100, -100}, {-32768, 100, -100},     {0, 100, -100},    {1, 100, -99},     {32767, 100, 32667},
      {-1, 0, 0},      {-32768, 32767, -32767}, {32767, 0, 32767}, {32767, 32767, 0},
  };
  for (const Case& c : cases) {
    EXPECT_EQ(pneumarc::centreSample(c.raw, c.centre), c.expected) << c.raw << " - " << c.centre;
  }
}

TEST(Readout, ClampsNegativeCountsBeforeCentring) {
  const uint8_t sensors[] = {0};
  const int16_t centres[] = {100};
  const int16_t weights[] = {1};
  const ReadoutModel model = {1, 1, sensors, centres, weights, 0, 0};
  Readout<1> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  EXPECT_EQ(tick(&r, {-5, 0, 0, 0, 0}).thetaMdeg, -100);
  EXPECT_EQ(tick(&r, {-32768, 0, 0, 0, 0}).thetaMdeg, -100);
  EXPECT_EQ(tick(&r, {1, 0, 0, 0, 0}).thetaMdeg, -99);
  EXPECT_EQ(tick(&r, {32767, 0, 0, 0, 0}).thetaMdeg, 32667);
}

// ---------------------------------------------------------------------------------------------
// Hand-computed readouts

namespace {

// m = 2 (pouches 0 and 2), L = 3, centres 100 and 200, W = [[1, 2, 3], [-1, 0, 4]].
const uint8_t kHandSensors[] = {0, 2};
const int16_t kHandCentres[] = {100, 200};
const int16_t kHandWeights[] = {1, 2, 3, -1, 0, 4};

// Raw ticks; pouches 1, 3, 4 are not selected and carry junk. Centred: (d0, d2) =
// (10, 30), (-10, -30), (0, 60), (50, 0), (0, 0), (0, 0), (0, 0).
const int16_t kHandTicks[][kMaxSensors] = {
    {110, 999, 230, -7, 32767}, {90, 1, 170, 2, 3},  {100, -9, 260, 8, 8}, {150, 4, 200, 4, 4},
    {100, 5, 200, 5, 5},        {100, 6, 200, 6, 6}, {100, 7, 200, 7, 7},
};

// theta(t) = sum_k W0[k] d0(t-k) + sum_k W2[k] d2(t-k):
//   t1: 1*10 - 1*30                                  = -20
//   t2: 1*(-10) + 2*10 - 1*(-30) + 0*30              =  40
//   t3: 1*0 + 2*(-10) + 3*10 - 1*60 + 0*(-30) + 4*30 =  70
//   t4: 1*50 + 2*0 + 3*(-10) - 0 + 0*60 + 4*(-30)    = -100
//   t5: 2*50 + 4*60                                  =  340
//   t6: 3*50                                         =  150
//   t7: everything has left the window               =  0
const int32_t kHandTheta[] = {-20, 40, 70, -100, 340, 150, 0};

// Same sums with bias 5, shift 2: round_half_up((theta + 5) / 4):
//   -15/4 = -3.75 -> -4;  45/4 = 11.25 -> 11;  75/4 = 18.75 -> 19;  -95/4 = -23.75 -> -24;
//   345/4 = 86.25 -> 86;  155/4 = 38.75 -> 39;  5/4 = 1.25 -> 1.
const int32_t kHandThetaBiasShift[] = {-4, 11, 19, -24, 86, 39, 1};

}  // namespace

TEST(Readout, MatchesHandComputedSumsThroughWrapAround) {
  const ReadoutModel model = {2, 3, kHandSensors, kHandCentres, kHandWeights, 0, 0};
  Readout<3> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  for (size_t t = 0; t < sizeof(kHandTheta) / sizeof(kHandTheta[0]); ++t) {
    const ReadoutResult out = tick(&r, kHandTicks[t]);
    EXPECT_EQ(out.thetaMdeg, kHandTheta[t]) << "tick " << t + 1;
    EXPECT_EQ(out.warming, t + 1 < 3) << "tick " << t + 1;
    EXPECT_FALSE(out.saturated);
  }
}

TEST(Readout, AppliesBiasShiftAndRounding) {
  const ReadoutModel model = {2, 3, kHandSensors, kHandCentres, kHandWeights, 5, 2};
  Readout<3> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  for (size_t t = 0; t < sizeof(kHandThetaBiasShift) / sizeof(kHandThetaBiasShift[0]); ++t) {
    EXPECT_EQ(tick(&r, kHandTicks[t]).thetaMdeg, kHandThetaBiasShift[t]) << "tick " << t + 1;
  }
}

TEST(Readout, ResetStartsWarmingAgainFromZeros) {
  const ReadoutModel model = {2, 3, kHandSensors, kHandCentres, kHandWeights, 0, 0};
  Readout<3> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  for (int t = 0; t < 4; ++t) (void)tick(&r, kHandTicks[t]);
  r.reset();
  const ReadoutResult out = tick(&r, kHandTicks[0]);
  EXPECT_EQ(out.thetaMdeg, -20);
  EXPECT_TRUE(out.warming);
}

TEST(Readout, SensorSubsetUsesOnlySelectedPouches) {
  // Sensors 2, 3, 5 of the paper = pouch indices 1, 2, 4. L = 2, centres 1000, 2000, 3000,
  // W = [[1, 10], [100, 1000], [-1, -10]].
  const uint8_t sensors[] = {1, 2, 4};
  const int16_t centres[] = {1000, 2000, 3000};
  const int16_t weights[] = {1, 10, 100, 1000, -1, -10};
  const ReadoutModel model = {3, 2, sensors, centres, weights, 0, 0};
  Readout<2> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  // t1: d = (1, 2, 3): 1*1 + 100*2 - 1*3 = 198.
  ReadoutResult out = tick(&r, {7777, 1001, 2002, 8888, 3003});
  EXPECT_EQ(out.thetaMdeg, 198);
  EXPECT_TRUE(out.warming);
  // t2: d = (4, 5, -6): 1*4 + 10*1 + 100*5 + 1000*2 - 1*(-6) - 10*3 = 2490.
  out = tick(&r, {-1, 1004, 2005, 32767, 2994});
  EXPECT_EQ(out.thetaMdeg, 2490);
  EXPECT_FALSE(out.warming);
  // Changing only the unselected pouches 0 and 3 changes nothing: t3 d = (0, 0, 0) -> 10*4 + 1000*5 - 10*(-6).
  out = tick(&r, {-32768, 1000, 2000, -32768, 3000});
  EXPECT_EQ(out.thetaMdeg, 5100);
  Readout<2> r2;
  ASSERT_EQ(r2.configure(model), Status::kOk);
  (void)tick(&r2, {0, 1001, 2002, 0, 3003});
  (void)tick(&r2, {32767, 1004, 2005, 12345, 2994});
  EXPECT_EQ(tick(&r2, {1, 1000, 2000, 1, 3000}).thetaMdeg, 5100);
}

TEST(Readout, SingleSensorLastPouch) {
  const uint8_t sensors[] = {4};
  const int16_t centres[] = {0};
  const int16_t weights[] = {3, -2};
  const ReadoutModel model = {1, 2, sensors, centres, weights, -1, 0};
  Readout<2> r;
  ASSERT_EQ(r.configure(model), Status::kOk);
  EXPECT_EQ(tick(&r, {9, 9, 9, 9, 10}).thetaMdeg, 29);  // 3*10 - 1
  EXPECT_EQ(tick(&r, {9, 9, 9, 9, 20}).thetaMdeg, 39);  // 3*20 - 2*10 - 1
}

// ---------------------------------------------------------------------------------------------
// Full scale: 5 x 20 terms with |W| = |d| = 32767 (and W = -32768)

namespace {

struct FullScaleCase {
  const char* name;
  int16_t weight;
  int16_t centre;
  int16_t raw;
};

// Independent reference: sum of 100 identical products in int64, __int128 and long double.
int64_t fullScaleSum(int16_t w, int16_t d) {
  int64_t sum = 0;
  __int128 wide = 0;
  long double ld = 0;
  for (int j = 0; j < 100; ++j) {
    sum += static_cast<int64_t>(w) * static_cast<int64_t>(d);
    wide += static_cast<__int128>(w) * d;
    ld += static_cast<long double>(w) * static_cast<long double>(d);
  }
  EXPECT_EQ(static_cast<__int128>(sum), wide);
  EXPECT_EQ(static_cast<long double>(sum), ld);  // exact: |sum| < 2^37, long double has >= 53 bits
  return sum;
}

}  // namespace

TEST(Readout, FullScaleInputsAreExact) {
  const FullScaleCase cases[] = {
      {"W=+32767 d=+32767", 32767, 0, 32767},  {"W=+32767 d=-32767", 32767, 32767, 0},
      {"W=-32767 d=+32767", -32767, 0, 32767}, {"W=-32767 d=-32767 (raw -32768 clamps to 0)", -32767, 32767, -32768},
      {"W=-32768 d=-32767", -32768, 32767, 0}, {"W=-32768 d=+32767", -32768, 0, 32767},
  };
  for (const FullScaleCase& c : cases) {
    int16_t weights[5 * 20];
    for (int16_t& w : weights) w = c.weight;
    const int16_t centres[5] = {c.centre, c.centre, c.centre, c.centre, c.centre};
    const uint8_t sensors[5] = {0, 1, 2, 3, 4};
    const int16_t d = static_cast<int16_t>((c.raw < 0 ? 0 : c.raw) - c.centre);
    const int64_t sum = fullScaleSum(c.weight, d);
    // 100 * 32767^2 = 107,367,628,900 and 100 * 32768 * 32767 = 107,370,905,600 (> 2^36).
    EXPECT_TRUE(sum == 107367628900LL || sum == -107367628900LL || sum == 107370905600LL || sum == -107370905600LL)
        << c.name;

    // shift 16: theta = floor((sum + 2^15) / 2^16), well inside int32.
    ReadoutModel model = {5, 20, sensors, centres, weights, 0, 16};
    Readout<20> r;
    ASSERT_EQ(r.configure(model), Status::kOk);
    const int16_t raw[5] = {c.raw, c.raw, c.raw, c.raw, c.raw};
    ReadoutResult out = {};
    for (int t = 0; t < 20; ++t) out = tick(&r, raw);
    EXPECT_FALSE(out.warming);
    __int128 q = static_cast<__int128>(sum) + 32768;
    q = q >= 0 ? q / 65536 : -((-q + 65535) / 65536);  // floor division written without >>
    EXPECT_EQ(out.thetaMdeg, static_cast<int64_t>(q)) << c.name;
    EXPECT_FALSE(out.saturated) << c.name;

    // shift 0: the sum itself does not fit int32 and saturates to the limit of its sign.
    model.shift = 0;
    ASSERT_EQ(r.configure(model), Status::kOk);
    for (int t = 0; t < 20; ++t) out = tick(&r, raw);
    EXPECT_EQ(out.thetaMdeg, sum > 0 ? kInt32Max : kInt32Min) << c.name;
    EXPECT_TRUE(out.saturated) << c.name;
  }
  EXPECT_EQ((107367628900LL + 32768) / 65536, 1638300);  // the first case, by hand
}

// ---------------------------------------------------------------------------------------------
// Rounding and saturation

TEST(ReadoutFinish, RoundsHalfUpAndSaturatesAtInt32Limits) {
  const int64_t k2p31 = 2147483648LL;
  struct Case {
    int64_t acc, bias;
    uint8_t shift;
    int64_t expected;
    bool saturated;
  } const cases[] = {
      {0, 0, 0, 0, false},
      {7, 0, 0, 7, false},
      {-7, 0, 0, -7, false},
      {1, 0, 1, 1, false},    // 0.5 -> 1
      {-1, 0, 1, 0, false},   // -0.5 -> 0 (half up, not away from zero)
      {-2, 0, 1, -1, false},  // -1
      {3, 0, 1, 2, false},    // 1.5 -> 2
      {-3, 0, 1, -1, false},  // -1.5 -> -1
      {5, 0, 2, 1, false},    // 1.25 -> 1
      {6, 0, 2, 2, false},    // 1.5 -> 2
      {-5, 0, 2, -1, false},  // -1.25 -> -1
      {-6, 0, 2, -1, false},  // -1.5 -> -1
      {-7, 0, 2, -2, false},  // -1.75 -> -2
      {2, -3, 0, -1, false},  // bias is added before rounding
      {1, 2, 2, 1, false},    // (1 + 2) / 4 = 0.75 -> 1
      {k2p31 - 1, 0, 0, kInt32Max, false},
      {k2p31, 0, 0, kInt32Max, true},
      {-k2p31, 0, 0, kInt32Min, false},
      {-k2p31 - 1, 0, 0, kInt32Min, true},
      {(k2p31 - 1) * 16 + 7, 0, 4, kInt32Max, false},  // rounds down to the limit
      {(k2p31 - 1) * 16 + 8, 0, 4, kInt32Max, true},   // rounds up past it
      {-k2p31 * 16 - 8, 0, 4, kInt32Min, false},       // -2^31 - 0.5 rounds up to -2^31
      {-k2p31 * 16 - 9, 0, 4, kInt32Min, true},
      {(1LL << 39) - 1, (1LL << 46) - 1, 30, 66048, false},     // floor(2^16 + 2^9 + (2^29 - 2) / 2^30)
      {-(1LL << 39) + 1, -(1LL << 46) + 1, 30, -66048, false},  // floor(-2^16 - 2^9 + (2^29 + 2) / 2^30)
      {(1LL << 39) - 1, (1LL << 46) - 1, 0, kInt32Max, true},
      {-(1LL << 39) + 1, -(1LL << 46) + 1, 0, kInt32Min, true},
  };
  for (const Case& c : cases) {
    bool saturated = !c.saturated;
    EXPECT_EQ(pneumarc::readoutFinish(c.acc, c.bias, c.shift, &saturated), c.expected)
        << c.acc << " + " << c.bias << " >> " << int(c.shift);
    EXPECT_EQ(saturated, c.saturated) << c.acc << " + " << c.bias << " >> " << int(c.shift);
  }
}

TEST(ReadoutRoundShift, FloorOfYPlusHalfOverPowerOfTwo) {
  struct Case {
    int64_t y;
    uint8_t shift;
    int64_t expected;
  } const cases[] = {
      {12345, 0, 12345},
      {-12345, 0, -12345},
      {1, 1, 1},                                   // 0.5 -> 1
      {-1, 1, 0},                                  // -0.5 -> 0
      {-3, 1, -1},                                 // -1.5 -> -1
      {32767, 16, 0},                              // 0.49998 -> 0
      {32768, 16, 1},                              // 0.5 -> 1
      {-32768, 16, 0},                             // -0.5 -> 0
      {-32769, 16, -1},                            // -0.50002 -> -1
      {(1LL << 46) + (1LL << 39) - 1, 30, 66048},  // 2^16 + 2^9 + 0.49999...
      {-(1LL << 46) - (1LL << 39) + 1, 30, -66048},
      {(1LL << 29), 30, 1},  // exactly 0.5
      {-(1LL << 29), 30, 0},
      {(1LL << 29) - 1, 30, 0},
      {-(1LL << 29) - 1, 30, -1},
      {(1LL << 61) + 12345, 62, 1},  // large y, large shift
  };
  for (const Case& c : cases) {
    EXPECT_EQ(pneumarc::readoutRoundShiftPortable(c.y, c.shift), c.expected) << c.y << " >> " << int(c.shift);
    __int128 q = static_cast<__int128>(c.y) + (c.shift ? (static_cast<__int128>(1) << (c.shift - 1)) : 0);
    const __int128 d = static_cast<__int128>(1) << c.shift;
    q = q >= 0 ? q / d : -((-q + d - 1) / d);  // floor division, written without >>
    EXPECT_EQ(static_cast<int64_t>(q), c.expected) << "the table itself: " << c.y << " >> " << int(c.shift);
  }
}

// ---------------------------------------------------------------------------------------------
// The dot product over any int16 inputs, against __int128

TEST(ReadoutDot, ExactForAnyInt16InputsAndStrides) {
  std::mt19937 rng(20261214);
  std::uniform_int_distribution<int> any16(-32768, 32767);
  std::uniform_int_distribution<int> extreme(0, 3);
  const int16_t extremes[4] = {-32768, -32767, 32767, 0};
  static int16_t weights[5 * 102];
  static int16_t samples[5 * 255];
  for (int trial = 0; trial < 300; ++trial) {
    const uint8_t rows = static_cast<uint8_t>(1 + trial % 5);
    const uint8_t lags = static_cast<uint8_t>(1 + (trial * 7) % 102);
    const uint8_t stride = static_cast<uint8_t>(lags + (trial % 3 == 0 ? 0 : (trial % 3 == 1 ? lags : 127)));
    const bool adversarial = trial % 4 == 0;
    for (int j = 0; j < rows * lags; ++j) {
      weights[j] = static_cast<int16_t>(adversarial ? extremes[extreme(rng)] : any16(rng));
    }
    for (int j = 0; j < rows * stride; ++j) {
      samples[j] = static_cast<int16_t>(adversarial ? extremes[extreme(rng)] : any16(rng));
    }
    __int128 expected = 0;
    for (int r = 0; r < rows; ++r) {
      for (int k = 0; k < lags; ++k) expected += static_cast<__int128>(weights[r * lags + k]) * samples[r * stride + k];
    }
    EXPECT_EQ(static_cast<__int128>(pneumarc::readoutDotPortable(weights, samples, rows, lags, stride)), expected)
        << "trial " << trial;
  }
}

TEST(ReadoutDot, LargestSumOf510Terms) {
  static int16_t weights[510];
  static int16_t samples[510];
  for (int j = 0; j < 510; ++j) weights[j] = samples[j] = -32768;
  // 510 * 2^30 = 547,608,330,240 < 2^39.
  EXPECT_EQ(pneumarc::readoutDotPortable(weights, samples, 5, 102, 102), 547608330240LL);
  for (int j = 0; j < 510; ++j) samples[j] = 32767;
  EXPECT_EQ(pneumarc::readoutDotPortable(weights, samples, 5, 102, 102), -510LL * 32768 * 32767);
}

// ---------------------------------------------------------------------------------------------
// Validation, state and the compiled-in model

TEST(Readout, RejectsInvalidModels) {
  const uint8_t sensors[] = {0, 2};
  const int16_t centres[] = {100, 200};
  const int16_t weights[6] = {};
  const ReadoutModel good = {2, 3, sensors, centres, weights, 0, 0};
  EXPECT_EQ(pneumarc::validateReadoutModel(good), Status::kOk);

  const uint8_t descending[] = {2, 0};
  const uint8_t repeated[] = {1, 1};
  const uint8_t outOfRange[] = {0, 5};
  const int16_t negativeCentre[] = {100, -1};
  struct Bad {
    const char* name;
    ReadoutModel model;
  } const bad[] = {
      {"no sensors", {0, 3, sensors, centres, weights, 0, 0}},
      {"six sensors", {6, 3, sensors, centres, weights, 0, 0}},
      {"no lags", {2, 0, sensors, centres, weights, 0, 0}},
      {"103 lags", {2, 103, sensors, centres, weights, 0, 0}},
      {"descending", {2, 3, descending, centres, weights, 0, 0}},
      {"repeated", {2, 3, repeated, centres, weights, 0, 0}},
      {"pouch 5", {2, 3, outOfRange, centres, weights, 0, 0}},
      {"negative centre", {2, 3, sensors, negativeCentre, weights, 0, 0}},
      {"shift 31", {2, 3, sensors, centres, weights, 0, 31}},
      {"bias 2^46", {2, 3, sensors, centres, weights, 1LL << 46, 0}},
      {"bias -2^46", {2, 3, sensors, centres, weights, -(1LL << 46), 0}},
      {"null sensors", {2, 3, nullptr, centres, weights, 0, 0}},
      {"null centres", {2, 3, sensors, nullptr, weights, 0, 0}},
      {"null weights", {2, 3, sensors, centres, nullptr, 0, 0}},
  };
  for (const Bad& b : bad) EXPECT_EQ(pneumarc::validateReadoutModel(b.model), Status::kInvalidArgument) << b.name;

  Readout<3> r;
  EXPECT_EQ(r.configure(bad[4].model), Status::kInvalidArgument);
  EXPECT_FALSE(r.configured());
  Readout<4> wrongLags;
  EXPECT_EQ(wrongLags.configure(good), Status::kInvalidArgument);
  const ReadoutModel edge = {2, 3, sensors, centres, weights, (1LL << 46) - 1, 30};
  EXPECT_EQ(r.configure(edge), Status::kOk);
}

TEST(Readout, NotReadyBeforeConfigure) {
  Readout<3> r;
  ReadoutResult out = {};
  EXPECT_EQ(r.push({1, 2, 3, 4, 5}), Status::kNotReady);
  EXPECT_EQ(r.estimate(&out), Status::kNotReady);
  EXPECT_EQ(r.update({1, 2, 3, 4, 5}, &out), Status::kNotReady);
}

TEST(ReadoutHash, Crc32CheckValue) {
  const char* digits = "123456789";
  EXPECT_EQ(pneumarc::readoutCrc32Update(0, reinterpret_cast<const uint8_t*>(digits), 9), 0xCBF43926u);
  const uint32_t part = pneumarc::readoutCrc32Update(0, reinterpret_cast<const uint8_t*>(digits), 4);
  EXPECT_EQ(pneumarc::readoutCrc32Update(part, reinterpret_cast<const uint8_t*>(digits) + 4, 5), 0xCBF43926u);
}

TEST(ReadoutHash, CanonicalSerialisation) {
  // m = 1, L = 2, pouch 3, centre 1000, W = {1, -2}, bias -5, shift 3 serialises to
  //   02 01 02 | 03 | e8 03 | 01 00 fe ff | fb ff ff ff ff ff ff ff | 03
  // whose zlib.crc32 is 0x00E1A0B0 (computed with Python's zlib).
  const uint8_t bytes[] = {0x02, 0x01, 0x02, 0x03, 0xE8, 0x03, 0x01, 0x00, 0xFE, 0xFF,
                           0xFB, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x03};
  EXPECT_EQ(pneumarc::readoutCrc32Update(0, bytes, sizeof bytes), 0x00E1A0B0u);
  const uint8_t sensors[] = {3};
  const int16_t centres[] = {1000};
  const int16_t weights[] = {1, -2};
  const ReadoutModel model = {1, 2, sensors, centres, weights, -5, 3};
  EXPECT_EQ(pneumarc::readoutModelHash(model), 0x00E1A0B0u);
}

// The checked-in header is `host train`'s model of the fixture trial (shared/fixtures/README.md);
// tests/checks/default_header.sh keeps it that. Whatever its numbers, the firmware must run exactly
// them: the model it reads is the header's, hashed as the header says, and its estimate of a
// steady input is shared/readout_format.md §1 worked out here from the header's constants.
TEST(DefaultModel, IsTheCheckedInHeaderAndMatchesItsHash) {
  using pneumarc::kReadoutBias;
  using pneumarc::kReadoutCentreCounts;
  using pneumarc::kReadoutLags;
  using pneumarc::kReadoutSensorCount;
  using pneumarc::kReadoutSensors;
  using pneumarc::kReadoutShift;
  using pneumarc::kReadoutWeights;
  const ReadoutModel& m = pneumarc::defaultReadoutModel();
  EXPECT_EQ(PNEUMARC_WEIGHTS_FORMAT, 2);
  ASSERT_EQ(m.sensorCount, kReadoutSensorCount);
  ASSERT_EQ(m.lags, kReadoutLags);
  EXPECT_EQ(m.bias, kReadoutBias);
  EXPECT_EQ(m.shift, kReadoutShift);
  int nonzero = 0;
  for (int i = 0; i < m.sensorCount; ++i) {
    EXPECT_EQ(m.sensors[i], kReadoutSensors[i]);
    EXPECT_EQ(m.centreCounts[i], kReadoutCentreCounts[i]);
    for (int k = 0; k < m.lags; ++k) {
      EXPECT_EQ(m.weights[i * m.lags + k], kReadoutWeights[i][k]) << "W[" << i << "][" << k << "]";
      nonzero += kReadoutWeights[i][k] != 0;
    }
  }
  EXPECT_EQ(pneumarc::validateReadoutModel(m), Status::kOk);
  EXPECT_EQ(pneumarc::readoutModelHash(m), pneumarc::kReadoutWeightsHash);
  EXPECT_EQ(pneumarc::verifyDefaultReadoutModel(), Status::kOk);
  EXPECT_TRUE(pneumarc::kReadoutTrained);
  EXPECT_GT(nonzero, 0) << "a trained model estimates something";

  // A steady input, every pouch 300 counts above its centre (clamped to 0..32767 first): once
  // warm, theta = (bias + sum_i (300 + c_i - centre_i) * sum_k W[i][k] + 2^(shift-1)) >> shift.
  int16_t raw[pneumarc::kMaxSensors] = {0, 0, 0, 0, 0};
  for (int i = 0; i < m.sensorCount; ++i) raw[kReadoutSensors[i]] = static_cast<int16_t>(kReadoutCentreCounts[i] + 300);
  int64_t acc = 0;
  for (int i = 0; i < m.sensorCount; ++i) {
    int64_t d = raw[kReadoutSensors[i]];
    d = (d < 0 ? 0 : d > 32767 ? 32767 : d) - kReadoutCentreCounts[i];
    for (int k = 0; k < m.lags; ++k) acc += d * kReadoutWeights[i][k];
  }
  const int64_t y = acc + kReadoutBias;
  const int64_t half = kReadoutShift > 0 ? (static_cast<int64_t>(1) << (kReadoutShift - 1)) : 0;
  const int64_t q = (y + half) >> kReadoutShift;  // arithmetic shift: floor, so rounding half up
  ASSERT_GE(q, kInt32Min);
  ASSERT_LE(q, kInt32Max);

  Readout<kReadoutLags> r;
  ASSERT_EQ(r.configure(m), Status::kOk);
  ReadoutResult out = {};
  for (int t = 0; t < kReadoutLags + 5; ++t) out = tick(&r, raw);
  EXPECT_EQ(out.thetaMdeg, q);
  EXPECT_FALSE(out.warming);
  EXPECT_FALSE(out.saturated);
}

#include "../gtest_main.inc"
