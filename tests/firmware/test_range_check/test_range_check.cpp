// The readout's training-range check (range_check.h, shared/readout_format.md §8).
//
// The rule, from the spec: a tick is out of range when a checked pouch's clamped count
// (clamp(raw, 0, 32767)) is below its minimum or above its maximum (both inclusive bounds);
// the flag is set on that tick and the holdTicks - 1 ticks after it. The golden cases of
// shared/golden/range_check.tsv (which the host's emulation reads too) and the expected values
// below are written from that rule by hand, not produced by the code under test.
#include <gtest/gtest.h>
#include <stdint.h>

#include <vector>

#include "../golden_tsv.h"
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

TEST(InputRange, EveryGoldenCaseGivesItsMasksAndFlagsTickByTick) {
  const std::string path = findGoldenFile("PNEUMARC_RANGE_GOLDEN", "shared/golden/range_check.tsv");
  const auto rows = readGoldenRows(path);
  ASSERT_GE(rows.size(), 10u) << path;
  for (const auto& row : rows) {
    ASSERT_EQ(row.size(), 2u);
    GoldenFields f = parseGoldenFields(row[1]);
    const std::vector<int64_t>& pouches = f["pouches"];
    std::vector<uint8_t> p8(pouches.begin(), pouches.end());
    std::vector<int16_t> lo(f["min"].begin(), f["min"].end()), hi(f["max"].begin(), f["max"].end());
    const InputRange range = {static_cast<uint8_t>(p8.size()), p8.data(), lo.data(), hi.data()};
    ASSERT_EQ(validateInputRange(range), Status::kOk) << row[0];
    RangeCheck check;
    ASSERT_EQ(check.configure(range, static_cast<uint8_t>(f["hold"].at(0))), Status::kOk) << row[0];
    const std::vector<int64_t>& raw = f["raw"];
    const size_t ticks = f["flagged"].size();
    ASSERT_EQ(raw.size(), ticks * kMaxSensors) << row[0];
    for (size_t t = 0; t < ticks; ++t) {
      int16_t counts[kMaxSensors];
      for (uint8_t q = 0; q < kMaxSensors; ++q) counts[q] = static_cast<int16_t>(raw[t * kMaxSensors + q]);
      const RangeViolation v = checkInputRange(range, counts);
      EXPECT_EQ(v.belowMask, f["below"].at(t)) << row[0] << ", tick " << t;
      EXPECT_EQ(v.aboveMask, f["above"].at(t)) << row[0] << ", tick " << t;
      EXPECT_EQ(check.update(counts), f["flagged"].at(t) != 0) << row[0] << ", tick " << t;
      EXPECT_EQ(check.last().belowMask, v.belowMask) << row[0] << ", tick " << t;
    }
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
