// The firmware's integer readout against shared/golden/readout_vectors.tsv, whose expected values
// come from tools/simavr/readout_ref.py (plain Python integers, written from
// shared/readout_format.md) through tools/make_readout_golden.py. tests/host/test_readout_golden.py
// checks the host's numpy emulation against the same file, so the firmware and the host agree to
// the last bit on every case: random, realistic, adversarial and full-scale models and counts.
#include <gtest/gtest.h>
#include <stdint.h>

#include <set>
#include <string>
#include <vector>

#include "readout.h"
#include "readout_golden.h"

using pneumarc::kMaxSensors;
using pneumarc::Readout;
using pneumarc::ReadoutModel;
using pneumarc::ReadoutResult;
using pneumarc::Status;

namespace {

// The lag counts the golden file uses (tools/make_readout_golden.py LAG_COUNTS): Readout<L> is a
// template, so each needs its own instantiation here. An L not in this list fails the case.
constexpr uint8_t kLagCounts[] = {1, 2, 3, 7, 20, 40, 64, 102};

const std::vector<ReadoutGoldenCase>& cases() {
  static const std::vector<ReadoutGoldenCase> loaded = loadReadoutGolden();
  return loaded;
}

// The case's model as the firmware holds it; the arrays live in the struct, which outlives the run.
struct GoldenModel {
  std::vector<uint8_t> sensors;
  std::vector<int16_t> centres;
  std::vector<int16_t> weights;
  ReadoutModel model;
  size_t ticks;

  explicit GoldenModel(const ReadoutGoldenCase& c) : model(), ticks(0) {
    for (int64_t s : c.many("sensors")) sensors.push_back(static_cast<uint8_t>(s));
    for (int64_t v : c.many("centres")) centres.push_back(static_cast<int16_t>(v));
    for (int64_t v : c.many("weights")) weights.push_back(static_cast<int16_t>(v));
    model = {static_cast<uint8_t>(sensors.size()),
             static_cast<uint8_t>(c.one("lags")),
             sensors.data(),
             centres.data(),
             weights.data(),
             c.one("bias", 0),
             static_cast<uint8_t>(c.one("shift"))};
    ticks = c.many("theta").size();
  }
};

// Runs every tick of the case through Readout<kLags>; returns the number of ticks that differ.
template <uint8_t kLags>
int runThroughReadout(const ReadoutGoldenCase& c, const GoldenModel& g) {
  Readout<kLags> r;
  EXPECT_EQ(r.configure(g.model), Status::kOk) << c.name;
  const std::vector<int64_t>& raw = c.many("raw");
  int bad = 0;
  for (size_t t = 0; t < g.ticks; ++t) {
    int16_t counts[kMaxSensors];
    for (uint8_t p = 0; p < kMaxSensors; ++p) counts[p] = static_cast<int16_t>(raw[t * kMaxSensors + p]);
    ReadoutResult out = {0x5A5A5A5A, true, true};
    EXPECT_EQ(r.update(counts, &out), Status::kOk);
    const bool same = out.thetaMdeg == c.many("theta")[t] && out.warming == (c.many("warming")[t] != 0) &&
                      out.saturated == (c.many("saturated")[t] != 0);
    if (!same && bad++ == 0) {
      ADD_FAILURE() << c.name << " tick " << t + 1 << ": theta " << out.thetaMdeg << " warming " << out.warming
                    << " saturated " << out.saturated << ", golden " << c.many("theta")[t] << " "
                    << c.many("warming")[t] << " " << c.many("saturated")[t];
    }
  }
  return bad;
}

int runForLags(const ReadoutGoldenCase& c, const GoldenModel& g) {
  switch (g.model.lags) {
    case 1:
      return runThroughReadout<1>(c, g);
    case 2:
      return runThroughReadout<2>(c, g);
    case 3:
      return runThroughReadout<3>(c, g);
    case 7:
      return runThroughReadout<7>(c, g);
    case 20:
      return runThroughReadout<20>(c, g);
    case 40:
      return runThroughReadout<40>(c, g);
    case 64:
      return runThroughReadout<64>(c, g);
    case 102:
      return runThroughReadout<102>(c, g);
    default:
      ADD_FAILURE() << c.name << ": " << int(g.model.lags) << " lags: add it to kLagCounts and the switch";
      return 1;
  }
}

bool fieldsComplete(const ReadoutGoldenCase& c) {
  const size_t m = c.many("sensors").size(), lags = static_cast<size_t>(c.one("lags", 0));
  const size_t ticks = c.many("theta").size();
  return m >= 1 && lags >= 1 && c.many("centres").size() == m && c.many("weights").size() == m * lags &&
         c.one("shift") >= 0 && c.one("hash") >= 0 && c.many("bias").size() == 1 && ticks >= 1 &&
         c.many("raw").size() == ticks * kMaxSensors && c.many("warming").size() == ticks &&
         c.many("saturated").size() == ticks;
}

}  // namespace

TEST(ReadoutGolden, TheFileHoldsEveryKindOfCase) {
  ASSERT_GE(cases().size(), 60u) << "read " << readoutGoldenPath();
  std::set<std::string> kinds;
  std::set<int64_t> lags;
  size_t saturated = 0, unsaturated = 0, warming = 0, ticks = 0;
  for (const ReadoutGoldenCase& c : cases()) {
    ASSERT_TRUE(fieldsComplete(c)) << c.name << ": a field is missing or has the wrong length";
    kinds.insert(c.kind);
    lags.insert(c.one("lags"));
    for (size_t t = 0; t < c.many("theta").size(); ++t) {
      ++ticks;
      (c.many("saturated")[t] ? saturated : unsaturated) += 1;
      warming += c.many("warming")[t] != 0;
    }
  }
  EXPECT_EQ(kinds, (std::set<std::string>{"spec", "random", "realistic", "adversarial"}));
  EXPECT_EQ(lags.size(), sizeof kLagCounts);
  for (uint8_t l : kLagCounts) EXPECT_EQ(lags.count(l), 1u) << int(l) << " lags are not exercised";
  EXPECT_GT(saturated, 50u);
  EXPECT_GT(unsaturated, 1000u);
  EXPECT_GT(warming, 100u);
  EXPECT_GT(ticks, 2500u);
}

TEST(ReadoutGolden, TheSpecsWorkedExampleIsInTheFile) {
  for (const ReadoutGoldenCase& c : cases()) {
    if (c.name == "worked_example") {
      EXPECT_EQ(c.one("hash"), 0x00E1A0B0);  // shared/readout_format.md §6
      return;
    }
  }
  FAIL() << "no worked_example case";
}

TEST(ReadoutGolden, ModelsValidateAndHashAsTheFileSays) {
  for (const ReadoutGoldenCase& c : cases()) {
    const GoldenModel g(c);
    EXPECT_EQ(pneumarc::validateReadoutModel(g.model), Status::kOk) << c.name;
    EXPECT_EQ(static_cast<int64_t>(pneumarc::readoutModelHash(g.model)), c.one("hash")) << c.name;
  }
}

TEST(ReadoutGolden, EveryTickThroughTheReadoutIsBitExact) {
  size_t compared = 0;
  for (const ReadoutGoldenCase& c : cases()) {
    const GoldenModel g(c);
    EXPECT_EQ(runForLags(c, g), 0) << c.name;
    compared += g.ticks;
  }
  EXPECT_GT(compared, 2500u);
}

// The same ticks without SampleHistory: windows built here from the raw counts (zeros before the
// reset), then the portable sum and the finish, as readout.h documents them.
TEST(ReadoutGolden, DotAndFinishOnWindowsBuiltFromTheCountsAgree) {
  for (const ReadoutGoldenCase& c : cases()) {
    const GoldenModel g(c);
    const size_t m = g.sensors.size(), lags = g.model.lags;
    const std::vector<int64_t>& raw = c.many("raw");
    for (size_t t = 0; t < g.ticks; ++t) {
      std::vector<int16_t> window(m * lags, 0);  // row stride = lags
      for (size_t i = 0; i < m; ++i) {
        for (size_t k = 0; k < lags && k <= t; ++k) {
          const int16_t count = static_cast<int16_t>(raw[(t - k) * kMaxSensors + g.sensors[i]]);
          window[i * lags + k] = pneumarc::centreSample(count, g.centres[i]);
        }
      }
      const int64_t acc = pneumarc::readoutDotPortable(g.weights.data(), window.data(), static_cast<uint8_t>(m),
                                                       static_cast<uint8_t>(lags), static_cast<uint8_t>(lags));
      bool saturated = false;
      const int32_t theta = pneumarc::readoutFinish(acc, g.model.bias, g.model.shift, &saturated);
      ASSERT_EQ(theta, c.many("theta")[t]) << c.name << " tick " << t + 1;
      ASSERT_EQ(saturated, c.many("saturated")[t] != 0) << c.name << " tick " << t + 1;
    }
  }
}

#include "../gtest_main.inc"
