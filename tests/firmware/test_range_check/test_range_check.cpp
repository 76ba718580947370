// The readout's training-range check (range_check.h, shared/readout_format.md §8).
//
// The rule, from the spec: a tick is out of range when a checked pouch's clamped count
// (clamp(raw, 0, 32767)) is below its minimum or above its maximum (both inclusive bounds);
// the flag is set on that tick and the holdTicks - 1 ticks after it. The expected masks and
// flags below are written from that rule by hand, not produced by the code under test.
#include <gtest/gtest.h>
#include <stdint.h>

#include <vector>

#include "../test_firmware/rig.h"
#include "range_check.h"
#include "readout_weights.h"

using pneumarc::checkInputRange;
using pneumarc::InputRange;
using pneumarc::kMaxSensors;
using pneumarc::RangeCheck;
using pneumarc::RangeViolation;
using pneumarc::Status;
using pneumarc::validateInputRange;

namespace {

// P2 in 1000..2000, P4 in 5..30000; P1, P3, P5 unchecked.
const uint8_t kPouches[] = {1, 3};
const int16_t kMin[] = {1000, 5};
const int16_t kMax[] = {2000, 30000};
const InputRange kRange = {2, kPouches, kMin, kMax};

constexpr uint8_t kP2 = 1u << 1;
constexpr uint8_t kP4 = 1u << 3;

}  // namespace

TEST(InputRange, ViolationsFollowTheRuleCaseByCase) {
  struct Case {
    const char* what;
    int16_t raw[kMaxSensors];
    uint8_t below;
    uint8_t above;
  };
  const Case cases[] = {
      {"both inside", {0, 1500, 0, 100, 0}, 0, 0},
      {"at both minima (bounds are inclusive)", {0, 1000, 0, 5, 0}, 0, 0},
      {"at both maxima", {0, 2000, 0, 30000, 0}, 0, 0},
      {"P2 one count below", {0, 999, 0, 100, 0}, kP2, 0},
      {"P2 one count above", {0, 2001, 0, 100, 0}, 0, kP2},
      {"P4 one count above", {0, 1500, 0, 30001, 0}, 0, kP4},
      {"P4 negative: clamped to 0, below 5", {0, 1500, 0, -1, 0}, kP4, 0},
      {"P2 below and P4 above", {0, 0, 0, 32767, 0}, kP2, kP4},
      {"unchecked pouches anywhere", {-32768, 1500, 32767, 100, 32767}, 0, 0},
      {"P2 most negative: clamped to 0", {0, -32768, 0, 100, 0}, kP2, 0},
  };
  for (const Case& c : cases) {
    int16_t raw[kMaxSensors];
    for (uint8_t p = 0; p < kMaxSensors; ++p) raw[p] = c.raw[p];
    const RangeViolation v = checkInputRange(kRange, raw);
    EXPECT_EQ(v.belowMask, c.below) << c.what;
    EXPECT_EQ(v.aboveMask, c.above) << c.what;
  }
}

TEST(InputRange, AnInvalidRangeIsRefused) {
  const uint8_t descending[] = {3, 1};
  const uint8_t repeated[] = {2, 2};
  const uint8_t pouch5[] = {1, 5};
  const uint8_t six[] = {0, 1, 2, 3, 4, 4};
  const int16_t six16[] = {0, 0, 0, 0, 0, 0};
  const int16_t negative[] = {-1, 5};
  const int16_t inverted[] = {1000, 5};
  const int16_t invertedMax[] = {999, 30000};
  const int16_t equal[] = {1000, 5};
  const int16_t equalMax[] = {1000, 5};
  struct Case {
    const char* what;
    InputRange range;
    Status want;
  };
  const Case cases[] = {
      {"the test range", kRange, Status::kOk},
      {"nothing checked, no arrays", {0, nullptr, nullptr, nullptr}, Status::kOk},
      {"six pouches", {6, six, six16, six16}, Status::kInvalidArgument},
      {"no pouch array", {2, nullptr, kMin, kMax}, Status::kInvalidArgument},
      {"no minima", {2, kPouches, nullptr, kMax}, Status::kInvalidArgument},
      {"no maxima", {2, kPouches, kMin, nullptr}, Status::kInvalidArgument},
      {"pouches descending", {2, descending, kMin, kMax}, Status::kInvalidArgument},
      {"a pouch twice", {2, repeated, kMin, kMax}, Status::kInvalidArgument},
      {"pouch index 5", {2, pouch5, kMin, kMax}, Status::kInvalidArgument},
      {"a negative minimum", {2, kPouches, negative, kMax}, Status::kInvalidArgument},
      {"a maximum below its minimum", {2, kPouches, inverted, invertedMax}, Status::kInvalidArgument},
      {"a one-count range (min = max)", {2, kPouches, equal, equalMax}, Status::kOk},
  };
  for (const Case& c : cases) {
    EXPECT_EQ(validateInputRange(c.range), c.want) << c.what;
    RangeCheck check;
    EXPECT_EQ(check.configure(c.range, 3), c.want) << c.what;
    EXPECT_EQ(check.enabled(), c.want == Status::kOk && c.range.count != 0) << c.what;
  }
}

namespace {

// Runs `ticks` through a check of kRange held for `hold` ticks: 'o' is a tick with P2 out of
// range (2500), 'i' one with every pouch inside. Returns the flags as a string of 'F' and '.'.
std::string flags(const char* ticks, uint8_t hold) {
  RangeCheck check;
  EXPECT_EQ(check.configure(kRange, hold), Status::kOk);
  std::string out;
  for (const char* t = ticks; *t; ++t) {
    const int16_t raw[kMaxSensors] = {0, static_cast<int16_t>(*t == 'o' ? 2500 : 1500), 0, 100, 0};
    out += check.update(raw) ? 'F' : '.';
  }
  return out;
}

}  // namespace

TEST(RangeCheck, TheFlagHoldsForTheWindowAfterEachOutOfRangeTick) {
  struct Case {
    const char* ticks;
    uint8_t hold;
    const char* want;
  };
  const Case cases[] = {
      {"iiiiii", 3, "......"},                                   // never out: never flagged
      {"ioiiiii", 3, ".FFF..."},                                 // the tick itself and 2 more: 3 ticks in all
      {"oiiii", 1, "F...."},                                     // a window of one tick: only the tick itself
      {"iooiiiii", 3, ".FFFF..."},                               // two in a row: 3 ticks from the last of them
      {"ioiioiiii", 3, ".FFFFFF.."},                             // a second one inside the hold starts it again
      {"oooo", 20, "FFFF"},                                      // out all along
      {"oiiiiiiiiiiiiiiiiiiiii", 20, "FFFFFFFFFFFFFFFFFFFF.."},  // L = 20: 20 ticks
  };
  for (const Case& c : cases) EXPECT_EQ(flags(c.ticks, c.hold), c.want) << c.ticks << " hold " << int(c.hold);
}

TEST(RangeCheck, LastSaysWhichPouchesAndResetForgetsTheHold) {
  RangeCheck check;
  ASSERT_EQ(check.configure(kRange, 5), Status::kOk);
  const int16_t out[kMaxSensors] = {0, 999, 0, 30001, 0};
  const int16_t in[kMaxSensors] = {0, 1500, 0, 100, 0};
  EXPECT_TRUE(check.update(out));
  EXPECT_EQ(check.last().belowMask, kP2);
  EXPECT_EQ(check.last().aboveMask, kP4);
  EXPECT_TRUE(check.update(in));  // held
  EXPECT_EQ(check.last().belowMask | check.last().aboveMask, 0);
  check.reset();
  EXPECT_FALSE(check.update(in));
}

TEST(RangeCheck, DisabledOrMisconfiguredItNeverFlags) {
  const int16_t wild[kMaxSensors] = {-32768, 32767, -1, 0, 32767};
  RangeCheck never;  // not configured
  EXPECT_FALSE(never.enabled());
  EXPECT_FALSE(never.update(wild));

  RangeCheck off;
  ASSERT_EQ(off.configure(InputRange{0, nullptr, nullptr, nullptr}, 20), Status::kOk);
  EXPECT_FALSE(off.enabled());
  EXPECT_FALSE(off.update(wild));

  RangeCheck noHold;
  EXPECT_EQ(noHold.configure(kRange, 0), Status::kInvalidArgument);  // a window of 0 ticks is no readout
  EXPECT_FALSE(noHold.enabled());
  EXPECT_FALSE(noHold.update(wild));

  RangeCheck reconfigured;  // configuring again forgets a running hold
  ASSERT_EQ(reconfigured.configure(kRange, 20), Status::kOk);
  EXPECT_TRUE(reconfigured.update(wild));
  ASSERT_EQ(reconfigured.configure(kRange, 20), Status::kOk);
  const int16_t in[kMaxSensors] = {0, 1500, 0, 100, 0};
  EXPECT_FALSE(reconfigured.update(in));
}

TEST(RangeCheck, TheDefaultRangeIsTheHeaders) {
  const InputRange r = pneumarc::defaultReadoutRange();
  EXPECT_EQ(validateInputRange(r), Status::kOk);
#if defined(PNEUMARC_READOUT_HAS_RANGE)
  ASSERT_EQ(r.count, pneumarc::kReadoutSensorCount);
  for (uint8_t i = 0; i < r.count; ++i) {
    EXPECT_EQ(r.pouches[i], pneumarc::kReadoutSensors[i]);
    EXPECT_EQ(r.minCounts[i], pneumarc::kReadoutRangeMinCounts[i]);
    EXPECT_EQ(r.maxCounts[i], pneumarc::kReadoutRangeMaxCounts[i]);
  }
#else
  EXPECT_EQ(r.count, 0);  // a header without a training range: nothing is checked
#endif
}

// ---------------------------------------------------------------------------------------------
// In the firmware: the status bit of every telemetry frame, and the info frame's field.

namespace {

using pneumarc::bench::Rig;
namespace wire = pneumarc::wire;

void setPouches(Rig* rig, const int16_t (&counts)[kMaxSensors]) {
  // The default pouch map: P1..P4 on ADS1115 #0 AIN0..AIN3, P5 on ADS1115 #1 AIN0.
  for (uint8_t ch = 0; ch < 4; ++ch) rig->adc0.setInput(ch, counts[ch]);
  rig->adc1.setInput(0, counts[4]);
}

wire::Info lastInfo(const Rig& rig) {
  const auto infos = rig.link.of(wire::FrameType::kInfo);
  EXPECT_FALSE(infos.empty());
  wire::Info info{};
  if (!infos.empty()) wire::decode(infos.back().payload.data(), &info);
  return info;
}

}  // namespace

TEST(FirmwareRangeCheck, EveryTelemetryFrameCarriesTheRuleAppliedToItsOwnCounts) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  const InputRange range = pneumarc::defaultReadoutRange();
  const wire::Info info = lastInfo(rig);
  EXPECT_EQ(info.readoutRangeCheck, range.count != 0 ? 1 : 0);

  // Inside (each pouch at its range's middle, or an arbitrary count when nothing is checked),
  // then the first checked pouch one count above for 3 rounds, then inside again; P1..P5 counts
  // come back in the frames, so the expected flag is worked out from what was sampled.
  int16_t inside[kMaxSensors] = {3000, 3100, 3200, 3300, 4000};
  for (uint8_t i = 0; i < range.count; ++i) {
    inside[range.pouches[i]] = static_cast<int16_t>((range.minCounts[i] + range.maxCounts[i]) / 2);
  }
  int16_t outside[kMaxSensors];
  for (uint8_t p = 0; p < kMaxSensors; ++p) outside[p] = inside[p];
  if (range.count != 0) outside[range.pouches[0]] = static_cast<int16_t>(range.maxCounts[0] + 1);
  setPouches(&rig, inside);
  rig.runWithHost(400000);
  setPouches(&rig, outside);
  rig.run(30000);
  setPouches(&rig, inside);
  rig.runWithHost(400000);

  const std::vector<wire::Telemetry> tel = rig.link.telemetry();
  ASSERT_GE(tel.size(), 70u);
  std::vector<bool> out(tel.size(), false);
  size_t outTicks = 0;
  for (size_t t = 0; t < tel.size(); ++t) {
    for (uint8_t i = 0; i < range.count; ++i) {
      int16_t c = tel[t].adcCounts[range.pouches[i]];
      if (c < 0) c = 0;
      out[t] = out[t] || c < range.minCounts[i] || c > range.maxCounts[i];
    }
    outTicks += out[t] ? 1 : 0;
  }
  const size_t lags = pneumarc::kReadoutLags;
  size_t flagged = 0;
  for (size_t t = 0; t < tel.size(); ++t) {
    bool want = false;
    for (size_t k = 0; k < lags && k <= t; ++k) want = want || out[t - k];  // ticks t-L+1 .. t
    const bool got = (tel[t].status & wire::status_bit::kReadoutOutOfRange) != 0;
    EXPECT_EQ(got, want) << "tick " << t;
    flagged += got ? 1 : 0;
  }
  if (range.count != 0) {
    EXPECT_GE(outTicks, 2u) << "the outside counts were sampled";
    EXPECT_EQ(flagged, outTicks + lags - 1) << "one run: the outside ticks, then L - 1 more";
  } else {
    EXPECT_EQ(flagged, 0u);
  }
}

#include "../gtest_main.inc"
