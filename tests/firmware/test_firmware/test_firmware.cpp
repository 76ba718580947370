// The whole firmware on the PC against fake devices: the tick, the waveform reaching the
// DACs, the safe state (boot, stop, end of trial, host silence, DAC fault), command
// validation, corrupt frames, ADC faults and overruns. Expected DAC codes come from the
// paper's Eq. 4 evaluated here in double precision, with the default regulator calibration
// (4095 codes over 0-30 psi, shared/calibration.md).
#include <gtest/gtest.h>
#include <math.h>

#include "readout_weights.h"
#include "rig.h"

using namespace pneumarc;
using bench::Rig;

namespace {

constexpr double kCodesPerPsi = 4095.0 / 30.0;
constexpr double kPi = 3.14159265358979323846;

int paperSineCode(double pmaxPsi, double tSec, double phase) {
  const double p = pmaxPsi / 2.0 * (1.0 + sin(2.0 * kPi * 0.1 * tSec + phase));
  return static_cast<int>(lround(p * kCodesPerPsi));
}

size_t firstActive(const std::vector<wire::Telemetry>& t) {
  for (size_t i = 0; i < t.size(); ++i) {
    if (t[i].status & wire::status_bit::kWaveformActive) return i;
  }
  return t.size();
}

}  // namespace

TEST(Firmware, BootZeroesEveryDacAndAnnouncesItself) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0);
  const auto events = rig.link.of(wire::FrameType::kEvent);
  ASSERT_FALSE(events.empty());
  wire::Event e;
  wire::decode(events[0].payload.data(), &e);
  EXPECT_EQ(e.code, static_cast<uint8_t>(wire::EventCode::kBoot));
  const auto infos = rig.link.of(wire::FrameType::kInfo);
  ASSERT_EQ(infos.size(), 1u);
  wire::Info info;
  wire::decode(infos[0].payload.data(), &info);
  EXPECT_EQ(info.protocolVersion, 1);
  EXPECT_EQ(info.tickHz, 100);
  EXPECT_EQ(info.tickBudgetOk, 1);
  EXPECT_EQ(info.readoutLags, 20);
  EXPECT_EQ(info.readoutSensorMask, 0x1F);
  EXPECT_EQ(info.pouchMap[4], 0x10);  // P5 on ADC 1, channel 0
  EXPECT_EQ(info.dacAddress[2], 0x62);
  EXPECT_EQ(info.hostTimeoutMs, 1000);
  EXPECT_EQ(info.weightsFormat, PNEUMARC_WEIGHTS_FORMAT);
  EXPECT_EQ(info.weightsHash, kReadoutWeightsHash);  // the generator's zlib.crc32, in the header
}

TEST(Firmware, ProgramsFactoryDacEepromsToZeroOnceSoPowerUpIsSafe) {
  Rig rig;
  for (auto& d : rig.dac) d.eeprom = 0x800;  // factory default: mid-scale at power-up
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  for (const auto& d : rig.dac) {
    EXPECT_EQ(d.eeprom, 0);
    EXPECT_EQ(d.eepromWrites, 1);
    EXPECT_EQ(d.code, 0);
    EXPECT_EQ(d.protocolErrors, 0);
  }
  int zeroed = 0;
  for (const auto& ev : rig.link.of(wire::FrameType::kEvent)) zeroed += ev.payload[0] == 6 ? 1 : 0;
  EXPECT_EQ(zeroed, 3);
  // The EEPROM write takes up to 50 ms, during which a DAC ignores writes: motion waits.
  rig.run(20000);
  rig.startWaveform(wire::Waveform::kCircular, 10000);
  rig.run(10000);
  const auto errors = rig.link.of(wire::FrameType::kError);
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_EQ(errors[0].payload[3], static_cast<uint8_t>(wire::ErrorCode::kOutputsBusy));
  EXPECT_FALSE(rig.fw.outputsActive());
  rig.run(30000);
  rig.startWaveform(wire::Waveform::kCircular, 10000);
  rig.run(10000);
  EXPECT_TRUE(rig.fw.outputsActive());
  // The next boot finds the EEPROMs at zero and leaves them alone.
  Firmware again(rig.bus, rig.clock, rig.link);
  ASSERT_EQ(again.begin(), Status::kOk);
  for (const auto& d : rig.dac) EXPECT_EQ(d.eepromWrites, 1);
}

TEST(Firmware, TicksAtOneHundredHertzWithConsecutiveSequenceNumbers) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.run(1000000);
  const auto t = rig.link.telemetry();
  EXPECT_GE(t.size(), 99u);
  EXPECT_LE(t.size(), 101u);
  for (size_t i = 1; i < rig.link.frames.size(); ++i) {
    EXPECT_EQ(static_cast<uint16_t>(rig.link.frames[i].header.seq - rig.link.frames[i - 1].header.seq), 1u);
  }
  const auto tf = rig.link.of(wire::FrameType::kTelemetry);
  for (size_t i = 1; i < tf.size(); ++i) EXPECT_EQ(tf[i].header.timeUs - tf[i - 1].header.timeUs, 10000u);
  EXPECT_GE(rig.link.of(wire::FrameType::kStats).size(), 1u);
  EXPECT_EQ(t.back().adcCounts[0], 3000);  // P1 = ADC 0 AIN0
  EXPECT_EQ(t.back().adcCounts[3], 3300);  // P4 = ADC 0 AIN3
  EXPECT_EQ(t.back().adcCounts[4], 4000);  // P5 = ADC 1 AIN0
  EXPECT_EQ(t.back().faults, 0);
  EXPECT_TRUE(t.back().status & wire::status_bit::kOutputsZero);
  EXPECT_FALSE(t.back().status & wire::status_bit::kReadoutWarming);
  EXPECT_TRUE(t.front().status & wire::status_bit::kReadoutWarming);
  EXPECT_EQ(rig.fw.stats().ticksOverrun, 0u);
}

TEST(Firmware, CircularWaveformReachesTheDacsAsThePaperDefinesIt) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.run(20000);
  rig.startWaveform(wire::Waveform::kCircular, 10000);
  rig.runWithHost(3000000);
  ASSERT_EQ(rig.link.of(wire::FrameType::kAck).size(), 16u);  // the start and 15 pings
  const auto t = rig.link.telemetry();
  const size_t k0 = firstActive(t);
  ASSERT_LT(k0 + 250, t.size());
  for (size_t k = 0; k < 250; ++k) {
    const double tSec = 0.01 * static_cast<double>(k);
    const wire::Telemetry& f = t[k0 + k];
    EXPECT_NEAR(f.dacCode[0], paperSineCode(10, tSec, 0), 1) << "tick " << k;
    EXPECT_NEAR(f.dacCode[1], paperSineCode(10, tSec, 2 * kPi / 3), 1) << "tick " << k;
    EXPECT_NEAR(f.dacCode[2], paperSineCode(10, tSec, 4 * kPi / 3), 1) << "tick " << k;
  }
  // Each frame reports the code its DAC was given: one write at boot, then one per tick.
  for (int d = 0; d < 3; ++d) {
    ASSERT_GE(rig.dac[d].history.size(), t.size() + 1);
    for (size_t k = 0; k < t.size(); ++k) EXPECT_EQ(t[k].dacCode[d], rig.dac[d].history[k + 1]) << d << " " << k;
  }
}

TEST(Firmware, StopZeroesTheDacsAtOnce) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.startWaveform(wire::Waveform::kAxial, 5000);
  rig.runWithHost(2600000);  // segment 3 near its peak
  EXPECT_GT(rig.dac[1].code, 0);
  rig.stop();
  for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0);
  EXPECT_FALSE(rig.fw.outputsActive());
}

TEST(Firmware, TrialEndsAfterItsDurationWithZeroOutputs) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.startWaveform(wire::Waveform::kTriangular, 10000, 500);  // 0.5 s = 50 ticks
  rig.runWithHost(1000000);
  const auto t = rig.link.telemetry();
  size_t active = 0;
  for (const auto& f : t) active += (f.status & wire::status_bit::kWaveformActive) ? 1 : 0;
  EXPECT_EQ(active, 50u);
  for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0);
  bool done = false;
  for (const auto& ev : rig.link.of(wire::FrameType::kEvent)) done |= ev.payload[0] == 2;
  EXPECT_TRUE(done);
}

TEST(Firmware, HostSilenceForcesEveryDacToZeroWithinTheTimeout) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.startWaveform(wire::Waveform::kCircular, 10000);  // the last host frame
  const uint32_t lastFrameUs = rig.clock.nowUs();
  rig.run(900000);
  EXPECT_TRUE(rig.fw.outputsActive());
  EXPECT_GT(rig.dac[0].code + rig.dac[1].code + rig.dac[2].code, 0);
  rig.run(100100);  // 1.0001 s after the last frame
  EXPECT_FALSE(rig.fw.outputsActive());
  for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0);
  EXPECT_LE(rig.clock.nowUs() - lastFrameUs, 1000100u);
  EXPECT_EQ(rig.fw.stats().hostTimeouts, 1u);
  rig.run(20000);
  const auto t = rig.link.telemetry();
  EXPECT_TRUE(t.back().status & wire::status_bit::kHostTimeout);
  EXPECT_TRUE(t.back().status & wire::status_bit::kOutputsZero);
}

TEST(Firmware, CorruptCommandFrameIsCountedAndNeverActedOn) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  const wire::StartWaveform cmd{static_cast<uint8_t>(wire::Waveform::kCircular), 10000, 0, 10000};
  std::vector<uint8_t> bytes = rig.frameBytes(wire::FrameType::kStartWaveform, cmd, wire::kStartWaveformPayloadSize);
  bytes[5] ^= 0x01;  // one bit flipped inside the frame: the CRC no longer matches
  rig.sendBytes(bytes);
  rig.sendBytes({0x03, 0x81, 0x01, 0x00});  // COBS of 81 01: too short for a header, a length error
  rig.run(100000);
  EXPECT_FALSE(rig.fw.outputsActive());
  for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0);
  EXPECT_TRUE(rig.link.of(wire::FrameType::kAck).empty());
  EXPECT_TRUE(rig.link.of(wire::FrameType::kError).empty());
  EXPECT_EQ(rig.fw.stats().rxFrames, 0u);
  EXPECT_EQ(rig.fw.stats().rxCrcErrors, 1u);
  EXPECT_EQ(rig.fw.stats().rxLengthErrors, 1u);
  const auto t = rig.link.telemetry();
  ASSERT_FALSE(t.empty());
  EXPECT_TRUE(t.front().faults & wire::faults_bit::kRxError);
  EXPECT_FALSE(t.back().faults & wire::faults_bit::kRxError);  // reported once, then cleared
}

TEST(Firmware, OutOfRangeCommandsGetAnErrorAndNoMotion) {
  struct Case {
    const char* what;
    uint8_t waveform;
    uint16_t pmaxMpsi;
    uint32_t periodMs;
    wire::ErrorCode expect;
  };
  const Case cases[] = {
      {"unknown waveform", 9, 5000, 10000, wire::ErrorCode::kUnknownWaveform},
      {"p_max above the 12 psi limit", 2, 12001, 10000, wire::ErrorCode::kPmaxOutOfRange},
      {"p_max zero", 2, 0, 10000, wire::ErrorCode::kPmaxOutOfRange},
      {"period not a whole tick", 2, 5000, 10005, wire::ErrorCode::kPeriodOutOfRange},
      {"period too long", 2, 5000, 300000, wire::ErrorCode::kPeriodOutOfRange},
  };
  for (const Case& c : cases) {
    Rig rig;
    ASSERT_EQ(rig.fw.begin(), Status::kOk);
    const wire::StartWaveform cmd{c.waveform, c.pmaxMpsi, 0, c.periodMs};
    rig.sendBytes(rig.frameBytes(wire::FrameType::kStartWaveform, cmd, wire::kStartWaveformPayloadSize));
    rig.run(50000);
    const auto errors = rig.link.of(wire::FrameType::kError);
    ASSERT_EQ(errors.size(), 1u) << c.what;
    wire::Error e;
    wire::decode(errors[0].payload.data(), &e);
    EXPECT_EQ(e.code, static_cast<uint8_t>(c.expect)) << c.what;
    EXPECT_EQ(e.cmdType, 131) << c.what;
    EXPECT_FALSE(rig.fw.outputsActive()) << c.what;
    for (const auto& d : rig.dac) EXPECT_EQ(d.code, 0) << c.what;
  }
}

TEST(Firmware, SetPressuresHoldsConstantCodesAndRejectsTooHigh) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  const wire::SetPressures ok{{2000, 0, 10000}, 0};
  rig.sendBytes(rig.frameBytes(wire::FrameType::kSetPressures, ok, wire::kSetPressuresPayloadSize));
  rig.runWithHost(100000);
  EXPECT_EQ(rig.dac[0].code, 273);  // 2 psi x 136.5 codes/psi = 273
  EXPECT_EQ(rig.dac[1].code, 0);
  EXPECT_EQ(rig.dac[2].code, 1365);  // 10 psi x 136.5 = 1365
  const wire::SetPressures tooHigh{{0, 12500, 0}, 0};
  rig.sendBytes(rig.frameBytes(wire::FrameType::kSetPressures, tooHigh, wire::kSetPressuresPayloadSize));
  rig.run(10000);
  EXPECT_EQ(rig.link.of(wire::FrameType::kError).size(), 1u);
  EXPECT_EQ(rig.dac[1].code, 0);
}

TEST(Firmware, NackingAdcRaisesItsFaultAndTheFirmwareKeepsTicking) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.run(200000);
  rig.bus.nackAddress(0x49);  // the ADC that reads P5
  rig.run(500000);
  const auto t = rig.link.telemetry();
  EXPECT_GE(t.size(), 69u);
  const wire::Telemetry& last = t.back();
  EXPECT_TRUE(last.faults & wire::faults_bit::kAdc1Error);
  EXPECT_TRUE(last.faults & wire::faults_bit::kPouch5Stale);
  EXPECT_FALSE(last.faults & wire::faults_bit::kPouch1Stale);
  EXPECT_EQ(last.adcCounts[4], 4000);  // the last good value is held, never 0
  EXPECT_EQ(last.adcCounts[0], 3000);  // the other ADC carries on
  EXPECT_GT(rig.fw.stats().adcNacks, 0u);
}

TEST(Firmware, NackingDacForcesTheSafeStateAndRefusesMotion) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.startWaveform(wire::Waveform::kCircular, 10000);
  rig.runWithHost(1000000);
  ASSERT_TRUE(rig.fw.outputsActive());
  rig.bus.nackAddress(0x61);
  rig.run(20000);
  EXPECT_FALSE(rig.fw.outputsActive());
  EXPECT_EQ(rig.dac[0].code, 0);
  EXPECT_EQ(rig.dac[2].code, 0);
  rig.startWaveform(wire::Waveform::kCircular, 10000);
  rig.run(10000);
  const auto errors = rig.link.of(wire::FrameType::kError);
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_EQ(errors[0].payload[3], static_cast<uint8_t>(wire::ErrorCode::kOutputFault));
  EXPECT_TRUE(rig.link.telemetry().back().faults & wire::faults_bit::kDacError);
  rig.bus.nackAddress(0x61, false);  // the DAC answers again: the zero writes clear the fault
  rig.run(20000);
  EXPECT_FALSE(rig.link.telemetry().back().faults & wire::faults_bit::kDacError);
}

TEST(Firmware, ReportsWhenTheTickRateCannotBeMetAndCountsOverruns) {
  FirmwareConfig fast = kDefaultFirmwareConfig;
  fast.tickHz = 400;  // 2.5 ms: four 860 SPS conversions in a row on ADC 0 need about 5 ms
  Rig rig(fast);
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  wire::Info info;
  wire::decode(rig.link.of(wire::FrameType::kInfo)[0].payload.data(), &info);
  EXPECT_EQ(info.tickBudgetOk, 0);
  EXPECT_GT(info.acquisitionUs, 2500);
  bool warned = false;
  for (const auto& ev : rig.link.of(wire::FrameType::kEvent)) warned |= ev.payload[0] == 5;
  EXPECT_TRUE(warned);
  rig.run(100000);
  EXPECT_GT(rig.fw.stats().ticksOverrun, 0u);
  const auto t = rig.link.telemetry();
  ASSERT_FALSE(t.empty());
  EXPECT_TRUE(t.back().status & wire::status_bit::kTickBudgetExceeded);
  size_t flagged = 0;
  for (const auto& f : t) flagged += (f.status & wire::status_bit::kTickOverrun) ? 1 : 0;
  EXPECT_EQ(flagged, rig.fw.stats().ticksOverrun);
}

TEST(Firmware, AFullTransmitQueueDropsWholeFramesAndSaysSo) {
  Rig rig;
  ASSERT_EQ(rig.fw.begin(), Status::kOk);
  rig.link.room = 0;  // the UART stops taking bytes
  rig.run(200000);
  EXPECT_GT(rig.fw.stats().txDropped, 0u);
  rig.link.room = 1 << 20;
  rig.run(50000);
  EXPECT_EQ(rig.link.bad, 0);  // never half a frame on the wire
  size_t flagged = 0;
  for (const auto& f : rig.link.telemetry()) flagged += (f.faults & wire::faults_bit::kTxOverflow) ? 1 : 0;
  EXPECT_EQ(flagged, 1u);  // the first frame that got through after the drops says so
}

#include "../gtest_main.inc"
