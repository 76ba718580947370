// Pressure -> MCP4725 code, against the formula of shared/calibration.md:
//   code = floor(offset + gain * min(p, p_max) + 1/2), clamped to 0..4095.
// Every expected code below is worked out by hand from that formula.
#include <gtest/gtest.h>

#include "regulator.h"

using pneumarc::ChannelCalibration;
using pneumarc::DacCommand;
using pneumarc::RegulatorMap;
using pneumarc::Status;

namespace {

struct Case {
  uint16_t pressureMpsi;
  uint16_t code;
  bool clamped;
};

void expectCases(const ChannelCalibration& cal, const Case* cases, size_t n) {
  ASSERT_EQ(pneumarc::validateCalibration(cal), Status::kOk);
  for (size_t i = 0; i < n; ++i) {
    const DacCommand cmd = pneumarc::pressureToDacCode(cal, cases[i].pressureMpsi);
    EXPECT_EQ(cmd.code, cases[i].code) << cases[i].pressureMpsi << " mpsi";
    EXPECT_EQ(cmd.clamped, cases[i].clamped) << cases[i].pressureMpsi << " mpsi";
  }
}

#define EXPECT_CASES(cal, cases) expectCases(cal, cases, sizeof(cases) / sizeof(cases[0]))

TEST(RegulatorDefaults, AreThoseOfCalibrationMd) {
  EXPECT_EQ(pneumarc::kDefaultChannelCalibration.gainMilliCodesPerPsi, 136500u);  // 4095 codes / 30 psi
  EXPECT_EQ(pneumarc::kDefaultChannelCalibration.offsetMilliCodes, 0);
  EXPECT_EQ(pneumarc::kDefaultChannelCalibration.maxPressureMpsi, 12000);
  EXPECT_EQ(pneumarc::kDacMaxCode, 4095);
}

// 136.5 codes/psi, offset 0, capped at 12 psi.
TEST(RegulatorDefaults, PressureToCode) {
  const Case cases[] = {
      {0, 0, false},        {1, 0, false},         // 0.1365
      {4, 1, false},                               // 0.546
      {1000, 137, false},                          // 136.5 rounds half up
      {3000, 410, false},                          // 409.5
      {5000, 683, false},                          // 682.5
      {7777, 1062, false},                         // 1061.5605
      {10000, 1365, false}, {11999, 1638, false},  // 1637.8635
      {12000, 1638, false},                        // 1638.0
      {12001, 1638, true},                         // capped at 12 psi
      {13000, 1638, true},  {65535, 1638, true},
  };
  EXPECT_CASES(pneumarc::kDefaultChannelCalibration, cases);
}

// Offset 100 codes, 100 codes/psi, capped at 30 psi.
TEST(RegulatorCustom, OffsetAndRoundGain) {
  const ChannelCalibration cal = {100000, 100000, 30000};
  const Case cases[] = {
      {0, 100, false},    {5, 101, false},  // 100.5
      {4, 100, false},                      // 100.4
      {5000, 600, false}, {30000, 3100, false}, {40000, 3100, true},
  };
  EXPECT_CASES(cal, cases);
}

// Offset -50.5 codes: below about 0.37 psi the code would be negative.
TEST(RegulatorCustom, NegativeOffsetClampsAtZero) {
  const ChannelCalibration cal = {-50500, 136500, 12000};
  const Case cases[] = {
      {0, 0, true},          // -50.5 -> floor(-50.0) = -50 -> clamped to 0
      {366, 0, true},        // -0.541
      {367, 0, false},       // -0.4045 rounds to 0: no clamping needed
      {370, 0, false},       // 0.005
      {1000, 86, false},     // 86.0
      {10000, 1315, false},  // 1314.5 rounds half up
  };
  EXPECT_CASES(cal, cases);
}

TEST(RegulatorCustom, HalfCodeBoundaries) {
  // -0.5 rounds to 0 (half up), -0.501 rounds to -1 and is clamped.
  const Case atMinusHalf[] = {{0, 0, false}};
  EXPECT_CASES((ChannelCalibration{-500, 1000, 1000}), atMinusHalf);
  const Case belowMinusHalf[] = {{0, 0, true}};
  EXPECT_CASES((ChannelCalibration{-501, 1000, 1000}), belowMinusHalf);
  // 1 code/psi: 0.499 -> 0, 0.5 -> 1, 1.499 -> 1, 1.5 -> 2.
  const Case oneCodePerPsi[] = {{499, 0, false}, {500, 1, false}, {1499, 1, false}, {1500, 2, false}};
  EXPECT_CASES((ChannelCalibration{0, 1000, 30000}), oneCodePerPsi);
  // 1.001 codes/psi, offset -0.001: p = 0.5 psi gives 0.4995 -> 0, 0.501 psi gives 0.500501 -> 1.
  // The sub-milli-code parts (0.0005, 0.000501) decide, so this checks the exact arithmetic.
  const Case subMilli[] = {{500, 0, false}, {501, 1, false}};
  EXPECT_CASES((ChannelCalibration{-1, 1001, 30000}), subMilli);
}

// 136.733 codes/psi, offset 12.345 codes (a fitted calibration).
TEST(RegulatorCustom, FractionalGainAndOffset) {
  const ChannelCalibration cal = {12345, 136733, 12000};
  const Case cases[] = {
      {0, 12, false},        // 12.345
      {7000, 969, false},    // 12.345 + 957.131 = 969.476
      {7001, 970, false},    // 12.345 + 957.267733 = 969.612733
      {12000, 1653, false},  // 12.345 + 1640.796 = 1653.141
  };
  EXPECT_CASES(cal, cases);
}

// A 0-15 psi regulator: 273 codes/psi, capped at its span.
TEST(RegulatorCustom, FifteenPsiRegulator) {
  const ChannelCalibration cal = {0, 273000, 15000};
  const Case cases[] = {
      {1000, 273, false},   {5000, 1365, false},  {10000, 2730, false},
      {12000, 3276, false}, {14999, 4095, false},  // 4094.727
      {15000, 4095, false},                        // 4095.0
      {15001, 4095, true},                         // capped at 15 psi
  };
  EXPECT_CASES(cal, cases);
}

// A maximum pressure beyond the DAC's range: the code itself is clamped at 4095.
TEST(RegulatorCustom, CodeClampsAtFullScale) {
  const ChannelCalibration cal = {0, 300000, 14000};  // 300 codes/psi
  const Case cases[] = {
      {13650, 4095, false},  // 4095.0
      {13651, 4095, false},  // 4095.3
      {13652, 4095, true},   // 4095.6 rounds to 4096
      {14000, 4095, true},   // 4200
  };
  EXPECT_CASES(cal, cases);
}

TEST(RegulatorValidate, Bounds) {
  EXPECT_EQ(pneumarc::validateCalibration({0, 0, 12000}), Status::kInvalidArgument);  // no gain
  EXPECT_EQ(pneumarc::validateCalibration({4095001, 136500, 12000}), Status::kInvalidArgument);
  EXPECT_EQ(pneumarc::validateCalibration({-4095001, 136500, 12000}), Status::kInvalidArgument);
  EXPECT_EQ(pneumarc::validateCalibration({4095000, 136500, 12000}), Status::kOk);
  EXPECT_EQ(pneumarc::validateCalibration({-4095000, 136500, 12000}), Status::kOk);
  // gain * max pressure must fit in 32 bits: 65537 * 65535 = 2^32 - 1 does, 65538 * 65535 does not.
  EXPECT_EQ(pneumarc::validateCalibration({0, 65537, 65535}), Status::kOk);
  EXPECT_EQ(pneumarc::validateCalibration({0, 65538, 65535}), Status::kInvalidArgument);
  EXPECT_EQ(pneumarc::validateCalibration({0, 0xFFFFFFFFu, 0}), Status::kOk);  // maximum 0 psi: always 0
  EXPECT_EQ(pneumarc::validateCalibration({0, 0xFFFFFFFFu, 1}), Status::kOk);
  EXPECT_EQ(pneumarc::validateCalibration({0, 0xFFFFFFFFu, 2}), Status::kInvalidArgument);
}

TEST(RegulatorValidate, ExtremesDoNotOverflow) {
  // Largest offset and gain * p: 4095 + 4294.967295 codes -> full scale, clamped.
  const Case top[] = {{1, 4095, true}, {0, 4095, false}};
  EXPECT_CASES((ChannelCalibration{4095000, 0xFFFFFFFFu, 1}), top);
  // Most negative offset with the largest gain * p: -4095 + 4294.967295 = 199.967 -> 200.
  const Case bottom[] = {{1, 200, false}, {0, 0, true}};
  EXPECT_CASES((ChannelCalibration{-4095000, 0xFFFFFFFFu, 1}), bottom);
  const Case zeroMax[] = {{0, 0, false}, {1, 0, true}, {65535, 0, true}};
  EXPECT_CASES((ChannelCalibration{0, 136500, 0}), zeroMax);
}

TEST(RegulatorMap, StartsAtDefaultsOnEveryChannel) {
  const RegulatorMap map;
  for (uint8_t ch = 0; ch < pneumarc::kRegulatorChannels; ++ch) {
    DacCommand cmd;
    ASSERT_EQ(map.toDacCode(ch, 10000, &cmd), Status::kOk);
    EXPECT_EQ(cmd.code, 1365);
    ChannelCalibration cal;
    ASSERT_EQ(map.calibration(ch, &cal), Status::kOk);
    EXPECT_EQ(cal.gainMilliCodesPerPsi, 136500u);
  }
}

TEST(RegulatorMap, BadChannelIsAnErrorNotACode) {
  RegulatorMap map;
  DacCommand cmd = {1234, true};
  EXPECT_EQ(map.toDacCode(3, 5000, &cmd), Status::kInvalidArgument);
  EXPECT_EQ(cmd.code, 1234);
  EXPECT_EQ(map.setCalibration(3, pneumarc::kDefaultChannelCalibration), Status::kInvalidArgument);
  ChannelCalibration cal = {7, 7, 7};
  EXPECT_EQ(map.calibration(255, &cal), Status::kInvalidArgument);
  EXPECT_EQ(cal.offsetMilliCodes, 7);
}

TEST(RegulatorMap, InvalidCalibrationKeepsThePreviousOne) {
  RegulatorMap map;
  ASSERT_EQ(map.setCalibration(1, {100000, 100000, 30000}), Status::kOk);
  EXPECT_EQ(map.setCalibration(1, {0, 0, 30000}), Status::kInvalidArgument);
  DacCommand cmd;
  ASSERT_EQ(map.toDacCode(1, 5000, &cmd), Status::kOk);
  EXPECT_EQ(cmd.code, 600);  // 100 + 100 * 5
}

TEST(RegulatorMap, EachChannelUsesItsOwnCalibration) {
  RegulatorMap map;
  ASSERT_EQ(map.setCalibration(0, {100000, 100000, 30000}), Status::kOk);
  ASSERT_EQ(map.setCalibration(2, {0, 273000, 15000}), Status::kOk);
  const uint16_t p[pneumarc::kRegulatorChannels] = {5000, 13000, 16000};
  DacCommand out[pneumarc::kRegulatorChannels];
  map.toDacCodes(p, out);
  EXPECT_EQ(out[0].code, 600);  // 100 + 100 * 5
  EXPECT_FALSE(out[0].clamped);
  EXPECT_EQ(out[1].code, 1638);  // default, capped at 12 psi
  EXPECT_TRUE(out[1].clamped);
  EXPECT_EQ(out[2].code, 4095);  // capped at 15 psi
  EXPECT_TRUE(out[2].clamped);
}

}  // namespace

#include "../gtest_main.inc"
