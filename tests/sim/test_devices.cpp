// Tests of the virtual rig's C device models (sim/devices/) against the datasheets: TI SBAS444D
// for the ADS1115, Microchip DS22039D for the MCP4725. Expected values are worked out from the
// datasheets' formulas and written as literals. Also the native board's EEPROM file
// (sim/eeprom_file.h, sim/file_nv_store.h), against the ATmega's 3.4 ms per byte.
#include <gtest/gtest.h>
#include <stdint.h>
#include <stdlib.h>
#include <sys/stat.h>

#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "ack_device.h"
#include "ads1115_model.h"
#include "eeprom_file.h"
#include "file_nv_store.h"
#include "i2c_model.h"
#include "mcp4725_model.h"

namespace {

// One whole transaction as a TWI master makes it: START, address, bytes, STOP.
struct Bus {
  i2c_bus_model bus;
  Bus() { i2c_bus_init(&bus); }

  // 1 when the address and every byte were acknowledged.
  int write(uint8_t addr, std::vector<uint8_t> bytes, uint64_t now) {
    if (!i2c_bus_start(&bus, addr, 0, now)) {
      i2c_bus_stop(&bus, now);
      return 0;
    }
    int ack = 1;
    for (uint8_t b : bytes) ack = ack && i2c_bus_write(&bus, b, now);
    i2c_bus_stop(&bus, now);
    return ack;
  }
  // The bytes read, or an empty vector when the address was not acknowledged.
  std::vector<uint8_t> read(uint8_t addr, size_t n, uint64_t now) {
    std::vector<uint8_t> out;
    if (!i2c_bus_start(&bus, addr, 1, now)) {
      i2c_bus_stop(&bus, now);
      return out;
    }
    for (size_t i = 0; i < n; ++i) out.push_back(i2c_bus_read(&bus, now));
    i2c_bus_stop(&bus, now);
    return out;
  }
  uint16_t reg(uint8_t addr, uint8_t pointer, uint64_t now) {
    EXPECT_EQ(write(addr, {pointer}, now), 1);
    const std::vector<uint8_t> r = read(addr, 2, now);
    EXPECT_EQ(r.size(), 2u);
    return r.size() == 2 ? static_cast<uint16_t>((r[0] << 8) | r[1]) : 0;
  }
};

struct AdsTest : ::testing::Test {
  Bus b;
  ads1115_model adc;
  void SetUp() override {
    ads1115_init(&adc, 0x48);
    ASSERT_EQ(i2c_bus_attach(&b.bus, &adc.dev), 0);
  }
  // Config write that starts a single-shot conversion; returns the ACK.
  int startWord(uint16_t word, uint64_t now) {
    return b.write(0x48, {0x01, static_cast<uint8_t>(word >> 8), static_cast<uint8_t>(word & 0xFF)}, now);
  }
  int16_t conversion(uint64_t now) { return static_cast<int16_t>(b.reg(0x48, 0x00, now)); }
};

// ---- ADS1115 --------------------------------------------------------------------------------

TEST_F(AdsTest, PowerOnRegisters) {
  // SBAS444D §9.6: Conversion 0000h, Config 8583h, Lo_thresh 8000h, Hi_thresh 7FFFh.
  EXPECT_EQ(b.reg(0x48, 0x00, 0), 0x0000);
  EXPECT_EQ(b.reg(0x48, 0x01, 0), 0x8583);
  EXPECT_EQ(b.reg(0x48, 0x02, 0), 0x8000);
  EXPECT_EQ(b.reg(0x48, 0x03, 0), 0x7FFF);
  EXPECT_EQ(ads1115_protocol_errors(&adc), 0u);
}

TEST_F(AdsTest, ReadWithoutPointerWriteUsesThePointerLastSet) {
  EXPECT_EQ(b.write(0x48, {0x01}, 0), 1);
  const std::vector<uint8_t> r = b.read(0x48, 2, 0);
  EXPECT_EQ(r, (std::vector<uint8_t>{0x85, 0x83}));
  const std::vector<uint8_t> again = b.read(0x48, 2, 0);
  EXPECT_EQ(again, (std::vector<uint8_t>{0x85, 0x83}));
}

TEST_F(AdsTest, ThresholdRegistersReadBackAsWritten) {
  EXPECT_EQ(b.write(0x48, {0x02, 0x12, 0x34}, 0), 1);
  EXPECT_EQ(b.write(0x48, {0x03, 0xAB, 0xCD}, 0), 1);
  EXPECT_EQ(b.reg(0x48, 0x02, 0), 0x1234);
  EXPECT_EQ(b.reg(0x48, 0x03, 0), 0xABCD);
  EXPECT_EQ(ads1115_protocol_errors(&adc), 0u);
}

// OS=1, MUX=100 (AIN0), PGA=000 (6.144 V), MODE=1, DR=111 (860 SPS), COMP_QUE=11: C1E3h.
constexpr uint16_t kStartAin0Fsr6144Sps860 = 0xC1E3;

TEST_F(AdsTest, SingleShotTimingFromTheStopOfTheConfigWrite) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 1000), 1);
  // 1/860 s = 1162.8 us, rounded up to 1163, plus 25 us power-up: done at 1000 + 1188 us.
  EXPECT_EQ(b.reg(0x48, 0x01, 1000), 0x41E3);  // OS reads 0 while converting, the rest as written
  EXPECT_EQ(b.reg(0x48, 0x01, 2187), 0x41E3);
  EXPECT_EQ(conversion(2187), 0);  // still the reset value
  EXPECT_EQ(b.reg(0x48, 0x01, 2188), 0xC1E3);
  EXPECT_EQ(conversion(2188), 5333);  // 1.0 V / 187.5 uV = 5333.3
  EXPECT_EQ(ads1115_conversions_started(&adc), 1u);
  EXPECT_EQ(ads1115_protocol_errors(&adc), 0u);
}

TEST_F(AdsTest, ConversionTimePerDataRate) {
  // 1/DR rounded up to whole us, + 25 us: 8, 16, 32, 64, 128, 250, 475, 860 SPS.
  const uint32_t expected[8] = {125025, 62525, 31275, 15650, 7838, 4025, 2131, 1188};
  for (unsigned dr = 0; dr < 8; ++dr) EXPECT_EQ(ads1115_conversion_us(dr), expected[dr]) << "DR " << dr;
  // Through the bus at 8 SPS: C103h = OS, MUX 100 (AIN0), PGA 000, single-shot, DR 000.
  ads1115_set_input_uv(&adc, 0, 100000);
  ASSERT_EQ(startWord(0xC103, 0), 1);
  EXPECT_EQ(b.reg(0x48, 0x01, 125024) & 0x8000, 0);
  EXPECT_EQ(b.reg(0x48, 0x01, 125025) & 0x8000, 0x8000);
  EXPECT_EQ(conversion(125025), 533);  // 0.1 V / 187.5 uV = 533.3
}

TEST_F(AdsTest, InputIsSampledAtTheStart) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 0), 1);
  ads1115_set_input_uv(&adc, 0, 2000000);
  EXPECT_EQ(conversion(1188), 5333);
}

TEST_F(AdsTest, OsWriteDuringAConversionHasNoEffect) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 0), 1);
  ads1115_set_input_uv(&adc, 0, 2000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 500), 1);
  EXPECT_EQ(b.reg(0x48, 0x01, 1188), 0xC1E3);  // ends at the first one's time
  EXPECT_EQ(conversion(1188), 5333);
  EXPECT_EQ(ads1115_conversions_started(&adc), 1u);
}

struct CountCase {
  unsigned pga;
  int32_t uv;
  int16_t counts;
};

TEST(Ads1115Counts, PerPgaWithRoundingAndClipping) {
  // counts = clamp(round(uv * 32768 / FSR), -32768, 32767), SBAS444D §9.3.3 Table 3.
  const CountCase cases[] = {
      {0, 1000000, 5333},                                        // 6.144 V: LSB 187.5 uV
      {0, -1000000, -5333},                                      // negative input, two's complement
      {0, 93750, 500},                                           // exactly 500 LSB
      {0, 93843, 500},                                           // 500.496 -> 500
      {0, 93844, 501},                                           // 500.501 -> 501
      {0, 6143812, 32767},                                       // 32766.997 -> 32767
      {0, 6144000, 32767},                                       // +FS: 32768 clips to 7FFFh
      {0, 9000000, 32767},                                       // beyond the range: the rail
      {0, -6144000, -32768},                                     // -FS: 8000h
      {0, -9000000, -32768}, {1, 1000000, 8000},                 // 4.096 V: LSB 125 uV
      {1, 4096000, 32767},   {2, 1000000, 16000},                // 2.048 V: LSB 62.5 uV
      {2, -2048000, -32768}, {3, 1000000, 32000},                // 1.024 V: LSB 31.25 uV
      {3, 1024000, 32767},   {4, 250000, 16000},                 // 0.512 V: LSB 15.625 uV
      {4, 1000000, 32767},   {5, 100000, 12800},                 // 0.256 V: LSB 7.8125 uV
      {5, -300000, -32768},  {6, 100000, 12800},                 // PGA 110 and 111 are also 0.256 V
      {7, 100000, 12800},    {0, 0, 0},           {0, -94, -1},  // -0.501 LSB -> -1
      {0, -93, 0},                                               // -0.496 LSB -> 0
  };
  for (const CountCase& c : cases) {
    EXPECT_EQ(ads1115_counts(c.uv, c.pga), c.counts) << "PGA " << c.pga << ", " << c.uv << " uV";
  }
}

TEST_F(AdsTest, CountsThroughTheBusAtSeveralPgasAndChannels) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ads1115_set_input_uv(&adc, 1, -500000);
  ads1115_set_input_uv(&adc, 2, 3000000);
  ads1115_set_input_uv(&adc, 3, 5000000);
  struct {
    uint16_t word;
    int16_t counts;
  } cases[] = {
      {0xC3E3, 8000},    // AIN0, 4.096 V
      {0xD5E3, -8000},   // AIN1, 2.048 V: -0.5 V / 62.5 uV
      {0xE1E3, 16000},   // AIN2, 6.144 V: 3 V / 187.5 uV
      {0xF3E3, 32767},   // AIN3, 4.096 V: 5 V is past +FS
      {0xF1E3, 26667},   // AIN3, 6.144 V: 26666.67
      {0x81E3, 8000},    // MUX 000, AIN0 - AIN1 = 1.5 V, 6.144 V
      {0xB1E3, -10667},  // MUX 011, AIN2 - AIN3 = -2 V: -10666.67
  };
  uint64_t t = 0;
  for (const auto& c : cases) {
    ASSERT_EQ(startWord(c.word, t), 1);
    t += 1188;
    EXPECT_EQ(conversion(t), c.counts) << std::hex << c.word;
    t += 1000;
  }
  EXPECT_EQ(ads1115_protocol_errors(&adc), 0u);
}

TEST_F(AdsTest, StuckConversionNeverFinishesUntilCleared) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ads1115_set_stuck(&adc, 1, 0);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 0), 1);
  EXPECT_EQ(b.reg(0x48, 0x01, 1000000) & 0x8000, 0);
  EXPECT_EQ(conversion(1000000), 0);
  ads1115_set_stuck(&adc, 0, 1000000);
  EXPECT_EQ(b.reg(0x48, 0x01, 1000000) & 0x8000, 0x8000);
  EXPECT_EQ(conversion(1000000), 5333);
}

TEST_F(AdsTest, StuckSetAfterTheConversionEndedDoesNotUndoIt) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 0), 1);
  ads1115_set_stuck(&adc, 1, 1188);
  EXPECT_EQ(b.reg(0x48, 0x01, 5000), 0xC1E3);
  EXPECT_EQ(conversion(5000), 5333);
}

TEST_F(AdsTest, ProtocolErrors) {
  EXPECT_EQ(b.write(0x48, {0x04}, 0), 1);  // reserved pointer bits
  EXPECT_EQ(ads1115_protocol_errors(&adc), 1u);
  EXPECT_EQ(b.write(0x48, {0x00, 0x12, 0x34}, 0), 1);  // Conversion is read-only
  EXPECT_EQ(ads1115_protocol_errors(&adc), 2u);
  EXPECT_EQ(b.reg(0x48, 0x00, 0), 0x0000);
  EXPECT_EQ(b.write(0x48, {0x02, 0x12}, 0), 1);  // half a register
  EXPECT_EQ(ads1115_protocol_errors(&adc), 3u);
  EXPECT_EQ(b.reg(0x48, 0x02, 0), 0x8000);
  EXPECT_EQ(b.write(0x48, {0x01, 0xC0, 0xE3}, 0), 1);  // MODE = 0: continuous, not modelled
  EXPECT_EQ(ads1115_protocol_errors(&adc), 4u);
  EXPECT_EQ(ads1115_conversions_started(&adc), 0u);
  EXPECT_EQ(b.write(0x48, {0x01}, 0), 1);
  EXPECT_EQ(b.read(0x48, 3, 0).size(), 3u);  // a third byte
  EXPECT_EQ(ads1115_protocol_errors(&adc), 5u);
}

TEST_F(AdsTest, ResetRestoresPowerOnState) {
  ads1115_set_input_uv(&adc, 0, 1000000);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 0), 1);
  EXPECT_EQ(conversion(2000), 5333);
  EXPECT_EQ(b.write(0x48, {0x03, 0x00, 0x01}, 2000), 1);
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 2000), 1);  // a conversion running at the reset
  i2c_bus_reset(&b.bus);
  EXPECT_EQ(b.reg(0x48, 0x01, 2001), 0x8583);
  EXPECT_EQ(b.reg(0x48, 0x00, 9000), 0x0000);
  EXPECT_EQ(b.reg(0x48, 0x03, 9000), 0x7FFF);
  // Inputs survive: they are the plant's, not the part's.
  ASSERT_EQ(startWord(kStartAin0Fsr6144Sps860, 9000), 1);
  EXPECT_EQ(conversion(9000 + 1188), 5333);
}

// ---- The bus --------------------------------------------------------------------------------

TEST(I2cBus, AttachRejectsDuplicatesAndOverflow) {
  Bus b;
  ads1115_model a[I2C_BUS_MAX_DEVICES + 1];
  for (int i = 0; i < I2C_BUS_MAX_DEVICES; ++i) {
    ads1115_init(&a[i], static_cast<uint8_t>(0x40 + i));
    EXPECT_EQ(i2c_bus_attach(&b.bus, &a[i].dev), 0);
  }
  ads1115_model dup;
  ads1115_init(&dup, 0x40);
  i2c_bus_model fresh;
  i2c_bus_init(&fresh);
  EXPECT_EQ(i2c_bus_attach(&fresh, &a[0].dev), 0);
  EXPECT_EQ(i2c_bus_attach(&fresh, &dup.dev), -1);  // address taken
  ads1115_init(&a[I2C_BUS_MAX_DEVICES], 0x50);
  EXPECT_EQ(i2c_bus_attach(&b.bus, &a[I2C_BUS_MAX_DEVICES].dev), -1);  // full
  ads1115_model bad;
  ads1115_init(&bad, 0x80);
  EXPECT_EQ(i2c_bus_attach(&fresh, &bad.dev), -1);  // not a 7-bit address
}

TEST(I2cBus, AbsentAddressNacksAndReadsOnes) {
  Bus b;
  EXPECT_EQ(b.write(0x48, {0x01}, 0), 0);
  EXPECT_EQ(i2c_bus_start(&b.bus, 0x48, 1, 0), 0);
  EXPECT_EQ(i2c_bus_read(&b.bus, 0), 0xFF);
  EXPECT_EQ(i2c_bus_write(&b.bus, 0x00, 0), 0);
  i2c_bus_stop(&b.bus, 0);
}

TEST(I2cBus, NackInjectionPerAddress) {
  Bus b;
  ads1115_model a0, a1;
  ads1115_init(&a0, 0x48);
  ads1115_init(&a1, 0x49);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &a0.dev), 0);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &a1.dev), 0);
  i2c_bus_set_nack(&b.bus, 0x49, 1);
  EXPECT_EQ(b.write(0x49, {0x01}, 0), 0);
  EXPECT_TRUE(b.read(0x49, 2, 0).empty());
  EXPECT_EQ(b.reg(0x48, 0x01, 0), 0x8583);  // the other device still answers
  // A NACKed write never reached the device: its conversion did not start.
  EXPECT_EQ(b.write(0x49, {0x01, 0xC1, 0xE3}, 0), 0);
  EXPECT_EQ(ads1115_conversions_started(&a1), 0u);
  // Injection survives a reset (it is the test's setting), and clears on request.
  i2c_bus_reset(&b.bus);
  EXPECT_EQ(b.write(0x49, {0x01}, 0), 0);
  i2c_bus_set_nack(&b.bus, 0x49, 0);
  EXPECT_EQ(b.reg(0x49, 0x01, 0), 0x8583);
}

TEST(I2cBus, RepeatedStartEndsTheWriteLikeAStop) {
  Bus b;
  ads1115_model a;
  ads1115_init(&a, 0x48);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &a.dev), 0);
  ads1115_set_input_uv(&a, 0, 1000000);
  ASSERT_EQ(i2c_bus_start(&b.bus, 0x48, 0, 100), 1);
  for (uint8_t byte : {0x01, 0xC1, 0xE3}) ASSERT_EQ(i2c_bus_write(&b.bus, byte, 100), 1);
  ASSERT_EQ(i2c_bus_start(&b.bus, 0x48, 1, 100), 1);  // repeated START: the conversion begins
  EXPECT_EQ(i2c_bus_read(&b.bus, 100), 0x41);
  EXPECT_EQ(i2c_bus_read(&b.bus, 100), 0xE3);
  i2c_bus_stop(&b.bus, 100);
  EXPECT_EQ(ads1115_conversions_started(&a), 1u);
  EXPECT_EQ(ads1115_config_read(&a, 1288), 0xC1E3);
}

// ---- MCP4725 --------------------------------------------------------------------------------

struct DacTest : ::testing::Test {
  Bus b;
  mcp4725_model dac;
  void SetUp() override {
    mcp4725_init(&dac, 0x60);
    ASSERT_EQ(i2c_bus_attach(&b.bus, &dac.dev), 0);
  }
};

TEST_F(DacTest, PowerOnStateLoadsTheFactoryEeprom) {
  EXPECT_EQ(mcp4725_code(&dac), 0xFFFF);  // nothing written yet
  EXPECT_EQ(mcp4725_dac_register(&dac), 0x800);
  // Status: RDY=1, POR=1, PD=00; DAC 800h as D11..D4, D3..D0 0000; EEPROM PD 00, 800h.
  EXPECT_EQ(b.read(0x60, 5, 0), (std::vector<uint8_t>{0xC0, 0x80, 0x00, 0x08, 0x00}));
}

TEST_F(DacTest, FastModeWrite) {
  // 0 0 PD1 PD0 D11..D8 = 0x0A, D7..D0 = 0xBC: code ABCh, normal mode.
  EXPECT_EQ(b.write(0x60, {0x0A, 0xBC}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0xABC);
  EXPECT_EQ(mcp4725_power_down(&dac), 0);
  EXPECT_EQ(b.read(0x60, 3, 0), (std::vector<uint8_t>{0xC0, 0xAB, 0xC0}));
  // PD1 PD0 = 10 (100 kOhm) with code 0: byte 2 = 0010 0000.
  EXPECT_EQ(b.write(0x60, {0x20, 0x00}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0);
  EXPECT_EQ(mcp4725_power_down(&dac), 2);
  EXPECT_EQ(b.read(0x60, 1, 0), (std::vector<uint8_t>{0xC4}));
  // Repeated pairs in one transfer: the last one holds.
  EXPECT_EQ(b.write(0x60, {0x01, 0x23, 0x0F, 0xFF}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0xFFF);
  EXPECT_EQ(mcp4725_protocol_errors(&dac), 0u);
}

TEST_F(DacTest, WriteDacRegisterCommand) {
  // C2 C1 C0 = 010, PD = 00: 40h; D11..D4 = 0x12; D3..D0 = 3 -> 0x30. Code 123h.
  EXPECT_EQ(b.write(0x60, {0x40, 0x12, 0x30}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0x123);
  EXPECT_EQ(mcp4725_power_down(&dac), 0);
  // PD = 01 (1 kOhm) sits in bits 2:1: 42h. Low nibble of byte 4 is don't-care.
  EXPECT_EQ(b.write(0x60, {0x42, 0xFF, 0xFF}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0xFFF);
  EXPECT_EQ(mcp4725_power_down(&dac), 1);
  EXPECT_EQ(b.read(0x60, 5, 0), (std::vector<uint8_t>{0xC2, 0xFF, 0xF0, 0x08, 0x00}));  // EEPROM untouched
  EXPECT_EQ(mcp4725_protocol_errors(&dac), 0u);
}

TEST_F(DacTest, WriteDacAndEepromSurvivesReset) {
  // C2 C1 C0 = 011, PD = 00: 60h; code 456h.
  EXPECT_EQ(b.write(0x60, {0x60, 0x45, 0x60}, 1000), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0x456);
  // RDY/BSY reads 0 during the EEPROM write (50 ms here), then 1.
  EXPECT_EQ(b.read(0x60, 5, 1000), (std::vector<uint8_t>{0x40, 0x45, 0x60, 0x04, 0x56}));
  EXPECT_EQ(b.read(0x60, 1, 51000), (std::vector<uint8_t>{0xC0}));
  EXPECT_EQ(b.write(0x60, {0x00, 0x10}, 51000), 1);
  i2c_bus_reset(&b.bus);
  EXPECT_EQ(mcp4725_code(&dac), 0xFFFF);         // not written since the reset
  EXPECT_EQ(mcp4725_dac_register(&dac), 0x456);  // loaded from the EEPROM
}

TEST_F(DacTest, ResetAfterFastWritesLoadsFactoryCode) {
  EXPECT_EQ(b.write(0x60, {0x0F, 0xFF}, 0), 1);
  i2c_bus_reset(&b.bus);
  EXPECT_EQ(mcp4725_code(&dac), 0xFFFF);
  EXPECT_EQ(mcp4725_dac_register(&dac), 0x800);
  EXPECT_EQ(mcp4725_power_down(&dac), 0);
}

TEST_F(DacTest, ShortAndReservedCommandsChangeNothing) {
  EXPECT_EQ(b.write(0x60, {0x0A, 0xBC}, 0), 1);
  EXPECT_EQ(b.write(0x60, {0x01}, 0), 1);  // fast mode cut short
  EXPECT_EQ(mcp4725_code(&dac), 0xABC);
  EXPECT_EQ(mcp4725_protocol_errors(&dac), 1u);
  EXPECT_EQ(b.write(0x60, {0x40, 0x12}, 0), 1);  // write DAC register cut short
  EXPECT_EQ(mcp4725_code(&dac), 0xABC);
  EXPECT_EQ(mcp4725_protocol_errors(&dac), 2u);
  EXPECT_EQ(b.write(0x60, {0x80, 0x00, 0x00}, 0), 1);  // C2 = 1: reserved
  EXPECT_EQ(mcp4725_code(&dac), 0xABC);
  EXPECT_EQ(mcp4725_protocol_errors(&dac), 3u);
}

TEST_F(DacTest, NackedWriteDoesNotReachTheDac) {
  i2c_bus_set_nack(&b.bus, 0x60, 1);
  EXPECT_EQ(b.write(0x60, {0x0A, 0xBC}, 0), 0);
  EXPECT_EQ(mcp4725_code(&dac), 0xFFFF);
  i2c_bus_set_nack(&b.bus, 0x60, 0);
  EXPECT_EQ(b.write(0x60, {0x0A, 0xBC}, 0), 1);
  EXPECT_EQ(mcp4725_code(&dac), 0xABC);
}

}  // namespace

// ---- F kind 4: a device that only acknowledges its address (sim/devices/ack_device.h) ------------

TEST(AckDevice, AppearsAcksOnlyItsAddressAndGoes) {
  Bus b;
  ads1115_model adc;
  ads1115_init(&adc, 0x48);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &adc.dev), 0);
  ack_device_model pool[ACK_DEVICE_POOL];
  for (ack_device_model& d : pool) ack_device_init(&d);
  EXPECT_EQ(b.write(0x23, {}, 0), 0);  // nothing there yet
  ASSERT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x23, 1), 0);
  EXPECT_EQ(b.write(0x23, {}, 0), 1);                                 // an address-only write, as a bus scan makes: ACK
  EXPECT_EQ(b.write(0x23, {0x00}, 0), 0);                             // a data byte: NACK
  EXPECT_EQ(b.read(0x23, 2, 0), (std::vector<uint8_t>{0xFF, 0xFF}));  // it drives nothing
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x23, 1), 0);  // already there: no change
  EXPECT_EQ(b.bus.count, 2);
  i2c_bus_reset(&b.bus);  // a power cycle keeps it: it is wired to the bus
  EXPECT_EQ(b.write(0x23, {}, 0), 1);
  ASSERT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x23, 0), 0);
  EXPECT_EQ(b.write(0x23, {}, 0), 0);
  EXPECT_EQ(b.bus.count, 1);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x23, 0), 0);  // gone already: no change
  EXPECT_EQ(b.read(0x48, 2, 0).size(), 2u);                              // the ADC still answers
}

TEST(AckDevice, RefusesTheRigsOwnAddressesAndAFullPool) {
  Bus b;
  ads1115_model adc;
  ads1115_init(&adc, 0x48);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &adc.dev), 0);
  ack_device_model pool[ACK_DEVICE_POOL];
  for (ack_device_model& d : pool) ack_device_init(&d);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x48, 1), -1);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x48, 0), -1);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x80, 1), -1);
  for (int i = 0; i < ACK_DEVICE_POOL; ++i) EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x10 + i, 1), 0);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x20, 1), -2);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x11, 0), 0);
  EXPECT_EQ(ack_device_set(&b.bus, pool, ACK_DEVICE_POOL, 0x20, 1), 0);  // the freed one
  EXPECT_EQ(b.write(0x20, {}, 0), 1);
  EXPECT_EQ(b.write(0x11, {}, 0), 0);
}

TEST(I2cBus, DetachMidTransferLeavesNobodyAnswering) {
  Bus b;
  ads1115_model adc;
  ads1115_init(&adc, 0x48);
  ASSERT_EQ(i2c_bus_attach(&b.bus, &adc.dev), 0);
  ASSERT_EQ(i2c_bus_start(&b.bus, 0x48, 1, 0), 1);
  i2c_bus_detach(&b.bus, &adc.dev);
  EXPECT_EQ(i2c_bus_read(&b.bus, 0), 0xFF);
  i2c_bus_stop(&b.bus, 0);
  EXPECT_EQ(i2c_bus_device(&b.bus, 0x48), nullptr);
  EXPECT_EQ(i2c_bus_attach(&b.bus, &adc.dev), 0);  // and it can come back
  EXPECT_EQ(i2c_bus_device(&b.bus, 0x48), &adc.dev);
}

// ---- the native board's EEPROM in a file (sim/eeprom_file.h, sim/file_nv_store.h) -------------

namespace {

// A clock the test sets, in microseconds.
class FakeClock : public pneumarc::Clock {
 public:
  uint32_t nowUs() override { return now; }
  uint32_t now = 0;
};

class EepromFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/pneumarc-eeprom-test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir = tmpl;
  }
  void TearDown() override { std::system(("rm -rf '" + dir + "'").c_str()); }

  std::vector<uint8_t> fileBytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  bool exists(const std::string& path) {
    struct stat st;
    return stat(path.c_str(), &st) == 0;
  }

  std::string dir;
};

}  // namespace

TEST_F(EepromFileTest, MissingFileReadsErasedAndIsCreatedWholeAtTheFirstWrite) {
  const std::string path = dir + "/sub/folder/board.eeprom";
  FakeClock clock;
  {
    pneumarc_sim::FileNvStore store(path.c_str(), &clock);
    ASSERT_EQ(store.error(), nullptr);
    EXPECT_EQ(store.size(), 4096u);
    EXPECT_EQ(store.read(0), 0xFF);
    EXPECT_EQ(store.read(4095), 0xFF);
    EXPECT_FALSE(exists(path));  // not before the first write
    EXPECT_TRUE(store.ready());
    store.write(7, 0x42);
    EXPECT_EQ(store.read(7), 0x42);
    const std::vector<uint8_t> bytes = fileBytes(path);
    ASSERT_EQ(bytes.size(), 4096u);  // written through at once, whole
    EXPECT_EQ(bytes[7], 0x42);
    EXPECT_EQ(bytes[6], 0xFF);
    EXPECT_EQ(bytes[8], 0xFF);
  }
  pneumarc_sim::FileNvStore again(path.c_str(), &clock);  // a restart loads it
  ASSERT_EQ(again.error(), nullptr);
  EXPECT_EQ(again.read(7), 0x42);
  EXPECT_EQ(again.read(8), 0xFF);
}

TEST_F(EepromFileTest, AByteWriteTakes3400UsAndABusyWriteIsAnError) {
  const std::string path = dir + "/board.eeprom";
  FakeClock clock;
  clock.now = 1000;
  pneumarc_sim::FileNvStore store(path.c_str(), &clock);
  store.write(0, 0x50);
  EXPECT_FALSE(store.ready());
  clock.now = 1000 + 3399;
  EXPECT_FALSE(store.ready());
  clock.now = 1000 + 3400;
  EXPECT_TRUE(store.ready());
  store.write(1, 0x43);
  EXPECT_EQ(store.error(), nullptr);
  clock.now += 100;
  store.write(2, 0x01);  // before ready(): the firmware broke the contract
  ASSERT_NE(store.error(), nullptr);
  EXPECT_NE(std::string(store.error()).find("before ready()"), std::string::npos) << store.error();
  EXPECT_EQ(store.read(2), 0xFF);
  EXPECT_EQ(fileBytes(path)[2], 0xFF);
  EXPECT_EQ(fileBytes(path)[1], 0x43);
}

TEST_F(EepromFileTest, APowerCycleEndsTheWriteInProgress) {
  FakeClock clock;
  clock.now = 50000;
  pneumarc_sim::FileNvStore store("", &clock);  // in memory only
  store.write(0, 1);
  clock.now = 20;  // the firmware's clock starts over: the write's start lies in its future
  EXPECT_TRUE(store.ready());
  clock.now = 100;
  store.write(1, 2);
  EXPECT_FALSE(store.ready());
  store.powerCycle();
  clock.now = 10;
  EXPECT_TRUE(store.ready());
  EXPECT_EQ(store.read(1), 2);  // with its byte written
  EXPECT_EQ(store.error(), nullptr);
}

TEST_F(EepromFileTest, AReadWhileAByteIsWrittenIsAnError) {
  FakeClock clock;
  pneumarc_sim::FileNvStore store("", &clock);
  store.write(10, 0xAB);
  clock.now = 3000;
  EXPECT_EQ(store.read(10), 0xAB);
  ASSERT_NE(store.error(), nullptr);
  EXPECT_NE(std::string(store.error()).find("NvStore::read before ready()"), std::string::npos) << store.error();
}

TEST_F(EepromFileTest, AFileOfAnotherSizeIsRefused) {
  const std::string path = dir + "/short.eeprom";
  std::ofstream(path, std::ios::binary) << std::string(1024, '\xFF');
  pneumarc_sim::FileNvStore store(path.c_str(), nullptr);
  ASSERT_NE(store.error(), nullptr);
  EXPECT_NE(std::string(store.error()).find("1024 bytes, but the EEPROM has 4096"), std::string::npos) << store.error();
}

TEST_F(EepromFileTest, AFolderThatCannotBeMadeIsRefusedAtOnce) {
  const std::string blocker = dir + "/plain-file";
  std::ofstream(blocker) << "x";
  const std::string path = blocker + "/board.eeprom";  // its folder would be a file
  pneumarc_sim::FileNvStore store(path.c_str(), nullptr);
  ASSERT_NE(store.error(), nullptr);
  EXPECT_NE(std::string(store.error()).find(path), std::string::npos) << store.error();
}

TEST_F(EepromFileTest, SyncWritesOnlyWhatChanged) {
  const std::string path = dir + "/avr.eeprom";
  eeprom_file e;
  ASSERT_EQ(eeprom_file_open(&e, path.c_str(), 4096), 0) << e.error;
  std::vector<uint8_t> chip(4096, 0xFF);
  EXPECT_EQ(eeprom_file_sync(&e, chip.data()), 0);
  EXPECT_FALSE(exists(path));  // nothing written, nothing created
  chip[0] = 0x50;
  chip[1] = 0x43;
  chip[100] = 0x00;
  EXPECT_EQ(eeprom_file_sync(&e, chip.data()), 1);
  EXPECT_EQ(fileBytes(path), chip);
  // A change to the file behind the board's back is not the chip's: the next sync leaves it.
  {
    std::fstream f(path, std::ios::binary | std::ios::in | std::ios::out);
    f.seekp(200);
    f.put('\x11');
  }
  chip[101] = 0x22;
  EXPECT_EQ(eeprom_file_sync(&e, chip.data()), 1);
  std::vector<uint8_t> want = chip;
  want[200] = 0x11;
  EXPECT_EQ(fileBytes(path), want);
  eeprom_file_close(&e);
  eeprom_file e2;
  ASSERT_EQ(eeprom_file_open(&e2, path.c_str(), 4096), 0) << e2.error;
  EXPECT_EQ(std::vector<uint8_t>(e2.bytes, e2.bytes + 4096), want);
  eeprom_file_close(&e2);
}
