// MCP4725 Fast Mode writes against Microchip DS22039D, Figure 6-1: after the address byte,
// byte 2 = C2 C1 PD1 PD0 D11 D10 D9 D8 (C2 C1 = 00 for fast mode), byte 3 = D7..D0. The
// expected bytes are literals decoded in the comments.
#include <gtest/gtest.h>

#include <vector>

#include "../fake_i2c_bus.h"
#include "mcp4725.h"

using pneumarc::Mcp4725;
using pneumarc::Mcp4725PowerDown;
using pneumarc::Status;
using pneumarc::fake::FakeI2cBus;
using pneumarc::fake::FakeI2cDevice;
using pneumarc::fake::I2cTransaction;
using pneumarc::fake::wr;

namespace {

// Accepts any write, as a present MCP4725 does; the bus log holds the bytes.
class AckingDevice : public FakeI2cDevice {
 public:
  Status onWrite(const uint8_t*, size_t) override { return Status::kOk; }
  Status onRead(uint8_t* data, size_t len) override {
    for (size_t i = 0; i < len; ++i) data[i] = 0;
    return Status::kOk;
  }
};

struct Rig {
  explicit Rig(uint8_t address) : dac(bus, address) { bus.attach(address, &device); }
  FakeI2cBus bus;
  AckingDevice device;
  Mcp4725 dac;
};

struct FastWriteCase {
  int32_t code;
  uint8_t byte2, byte3;
  bool clamped;
  uint16_t sent;
};

// clang-format off
const FastWriteCase kFastWriteCases[] = {
    {0,     0x00, 0x00, false, 0},     // 00 00 0000 | 0000 0000
    {1,     0x00, 0x01, false, 1},     // 00 00 0000 | 0000 0001
    {255,   0x00, 0xFF, false, 255},   // 00 00 0000 | 1111 1111
    {256,   0x01, 0x00, false, 256},   // 00 00 0001 | 0000 0000
    {2048,  0x08, 0x00, false, 2048},  // 00 00 1000 | 0000 0000  (mid-scale, VDD/2)
    {4095,  0x0F, 0xFF, false, 4095},  // 00 00 1111 | 1111 1111  (full scale)
    {4096,  0x0F, 0xFF, true,  4095},  // clamped to 4095
    {5000,  0x0F, 0xFF, true,  4095},  // clamped to 4095
    {-1,    0x00, 0x00, true,  0},     // clamped to 0
    {-70000, 0x00, 0x00, true, 0},     // clamped to 0
};
// clang-format on

}  // namespace

TEST(Mcp4725, FastWriteBytesFromFigure6_1) {
  for (const FastWriteCase& c : kFastWriteCases) {
    uint8_t out[2] = {0xAA, 0xAA};
    bool clamped = !c.clamped;
    ASSERT_EQ(pneumarc::mcp4725EncodeFastWrite(c.code, Mcp4725PowerDown::kNormal, out, &clamped), Status::kOk);
    EXPECT_EQ(out[0], c.byte2) << c.code;
    EXPECT_EQ(out[1], c.byte3) << c.code;
    EXPECT_EQ(clamped, c.clamped) << c.code;
  }
}

TEST(Mcp4725, DriverSendsOneTwoByteWriteToItsAddress) {
  // The rig's three DACs: an MCP4725A0 at 0x60 and 0x61, an MCP4725A1 at 0x62.
  for (uint8_t address : {0x60, 0x61, 0x62}) {
    for (const FastWriteCase& c : kFastWriteCases) {
      Rig r(address);
      ASSERT_EQ(r.dac.write(c.code), Status::kOk) << c.code;
      const std::vector<I2cTransaction> expected = {wr(address, {c.byte2, c.byte3})};
      EXPECT_EQ(r.bus.log(), expected) << c.code;
      EXPECT_EQ(r.dac.lastClamped(), c.clamped) << c.code;
      EXPECT_EQ(r.dac.clamps(), c.clamped ? 1u : 0u) << c.code;
      EXPECT_EQ(r.dac.lastCode(), c.sent) << c.code;
    }
  }
}

TEST(Mcp4725, PowerDownModesSetPd1Pd0AndLoadZero) {
  // PD1 PD0 in bits 5:4 of byte 2: 01 = 1 kOhm, 10 = 100 kOhm, 11 = 500 kOhm to ground.
  struct {
    Mcp4725PowerDown mode;
    uint8_t byte2;
    const char* name;
  } const cases[] = {
      {Mcp4725PowerDown::kPulldown1k, 0x10, "pulldown_1k"},      // 00 01 0000
      {Mcp4725PowerDown::kPulldown100k, 0x20, "pulldown_100k"},  // 00 10 0000
      {Mcp4725PowerDown::kPulldown500k, 0x30, "pulldown_500k"},  // 00 11 0000
  };
  for (const auto& c : cases) {
    Rig r(0x60);
    ASSERT_EQ(r.dac.write(3000), Status::kOk);
    r.bus.clearLog();
    ASSERT_EQ(r.dac.powerDown(c.mode), Status::kOk) << c.name;
    const std::vector<I2cTransaction> expected = {wr(0x60, {c.byte2, 0x00})};
    EXPECT_EQ(r.bus.log(), expected) << c.name;
    EXPECT_EQ(r.dac.lastCode(), 0u);
    EXPECT_STREQ(pneumarc::mcp4725PowerDownName(c.mode), c.name);
  }
  EXPECT_STREQ(pneumarc::mcp4725PowerDownName(Mcp4725PowerDown::kNormal), "normal");
  EXPECT_STREQ(pneumarc::mcp4725PowerDownName(Mcp4725PowerDown::kCount), "unknown");
}

TEST(Mcp4725, PowerDownRejectsNormalAndInvalidModes) {
  Rig r(0x60);
  EXPECT_EQ(r.dac.powerDown(Mcp4725PowerDown::kNormal), Status::kInvalidArgument);
  EXPECT_EQ(r.dac.powerDown(static_cast<Mcp4725PowerDown>(4)), Status::kInvalidArgument);
  uint8_t out[2];
  EXPECT_EQ(pneumarc::mcp4725EncodeFastWrite(0, static_cast<Mcp4725PowerDown>(9), out, nullptr),
            Status::kInvalidArgument);
  EXPECT_TRUE(r.bus.log().empty());
}

TEST(Mcp4725, NackIsReturnedAndCounted) {
  Rig r(0x62);
  ASSERT_EQ(r.dac.write(1234), Status::kOk);
  r.bus.nackAddress(0x62);
  EXPECT_EQ(r.dac.write(2000), Status::kNack);
  EXPECT_EQ(r.dac.write(2001), Status::kNack);
  EXPECT_EQ(r.dac.nacks(), 2u);
  EXPECT_EQ(r.dac.lastCode(), 1234u) << "a NACKed code was not applied";
  r.bus.nackAddress(0x62, false);
  r.bus.failNext(Status::kBusError);
  EXPECT_EQ(r.dac.write(2002), Status::kBusError);
  EXPECT_EQ(r.dac.busErrors(), 1u);
  EXPECT_EQ(r.dac.nacks(), 2u);
}

TEST(Mcp4725, AbsentDeviceNacks) {
  FakeI2cBus bus;  // nothing attached at 0x63
  Mcp4725 dac(bus, 0x63);
  EXPECT_EQ(dac.write(100), Status::kNack);
  EXPECT_EQ(dac.nacks(), 1u);
}

namespace {

// Answers reads with fixed bytes, as a device holding known registers does.
class ReadableDevice : public FakeI2cDevice {
 public:
  explicit ReadableDevice(std::vector<uint8_t> bytes) : bytes_(bytes) {}
  Status onWrite(const uint8_t*, size_t) override { return Status::kOk; }
  Status onRead(uint8_t* data, size_t len) override {
    for (size_t i = 0; i < len; ++i) data[i] = i < bytes_.size() ? bytes_[i] : 0;
    return Status::kOk;
  }

 private:
  std::vector<uint8_t> bytes_;
};

}  // namespace

TEST(Mcp4725, ReadBackDecodesFigure6_3) {
  struct {
    std::vector<uint8_t> bytes;
    bool ready, por;
    uint8_t pd;
    uint16_t dac;
    uint8_t eepromPd;
    uint16_t eeprom;
  } cases[] = {
      // A factory-fresh part after power-up: RDY 1, POR 1, PD 00; DAC = EEPROM = 0x800
      // (Table 5-3: D11 = 1). Byte 1 1100 0000, bytes 2-3 1000 0000 | 0000 xxxx,
      // byte 4 x00x 1000, byte 5 0000 0000.
      {{0xC0, 0x80, 0x00, 0x08, 0x00}, true, true, 0, 0x800, 0, 0x800},
      // EEPROM write in progress (RDY 0), DAC 0xABC with PD 10, EEPROM 0x123 with PD 01:
      // byte 1 0100 0100, bytes 2-3 1010 1011 | 1100 0000, byte 4 0010 0001, byte 5 0010 0011.
      {{0x44, 0xAB, 0xC0, 0x21, 0x23}, false, true, 2, 0xABC, 1, 0x123},
  };
  for (const auto& c : cases) {
    FakeI2cBus bus;
    ReadableDevice device(c.bytes);
    bus.attach(0x60, &device);
    Mcp4725 dac(bus, 0x60);
    pneumarc::Mcp4725Readback r{};
    ASSERT_EQ(dac.readBack(&r), Status::kOk);
    EXPECT_EQ(r.ready, c.ready);
    EXPECT_EQ(r.por, c.por);
    EXPECT_EQ(static_cast<uint8_t>(r.powerDown), c.pd);
    EXPECT_EQ(r.dacCode, c.dac);
    EXPECT_EQ(static_cast<uint8_t>(r.eepromPowerDown), c.eepromPd);
    EXPECT_EQ(r.eepromCode, c.eeprom);
  }
}

TEST(Mcp4725, WriteDacAndEepromBytesFromFigure6_2) {
  // Byte 2 = C2 C1 C0 x x PD1 PD0 x = 011 00 00 0; bytes 3-4 = D11..D4, D3..D0 0000.
  struct {
    uint16_t code;
    uint8_t b2, b3, b4;
  } cases[] = {{0, 0x60, 0x00, 0x00}, {0xABC, 0x60, 0xAB, 0xC0}, {4095, 0x60, 0xFF, 0xF0}};
  for (const auto& c : cases) {
    Rig r(0x62);
    ASSERT_EQ(r.dac.writeDacAndEeprom(c.code), Status::kOk);
    const std::vector<I2cTransaction> expected = {wr(0x62, {c.b2, c.b3, c.b4})};
    EXPECT_EQ(r.bus.log(), expected) << c.code;
    EXPECT_EQ(r.dac.lastCode(), c.code);
  }
  Rig r(0x62);
  EXPECT_EQ(r.dac.writeDacAndEeprom(4096), Status::kInvalidArgument);
  EXPECT_TRUE(r.bus.log().empty());
}

TEST(Mcp4725, ReadBackNackIsReturnedAndCounted) {
  FakeI2cBus bus;  // nothing attached: every address NACKs
  Mcp4725 dac(bus, 0x61);
  pneumarc::Mcp4725Readback r{};
  EXPECT_EQ(dac.readBack(&r), Status::kNack);
  EXPECT_EQ(dac.nacks(), 1u);
}
