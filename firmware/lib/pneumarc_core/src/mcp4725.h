// Microchip MCP4725 12-bit DAC over I2C, written with the Fast Mode write command, which updates
// the DAC register and the power-down bits without touching the EEPROM.
//
// Facts from the datasheet, Microchip DS22039D (2009):
//   §6.1.1 "Write Command for Fast Mode (C2 = 0, C1 = 0, C0 = X)" and Figure 6-1 "Fast Mode
//   Write Command": after the address byte, byte 2 = C2 C1 PD1 PD0 D11 D10 D9 D8, byte 3 =
//   D7..D0; the device updates VOUT at the ACK of byte 3.
//   Table 6-2 "Write Command Type": C2 C1 C0 = 0 0 x fast mode, 0 1 0 write DAC register,
//   0 1 1 write DAC register and EEPROM.
//   Power-down bits (§5.2, Table 5-2): PD1 PD0 = 00 normal, 01 / 10 / 11 = VOUT pulled to
//   ground through 1 kOhm / 100 kOhm / 500 kOhm with the output amplifier off.
//   §6.0 / §7.2 device addressing: 1100 A2 A1 A0, where A2 and A1 are fixed at the factory
//   (the part's ordering code MCP4725A0..A3) and A0 is the A0 pin.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "i2c_bus.h"
#include "status.h"

namespace pneumarc {

namespace mcp4725 {

// 7-bit addresses. One part has one A0 pin, so three DACs need two factory variants, e.g.
// MCP4725A0 at 0x60/0x61 and MCP4725A1 at 0x62/0x63.
constexpr uint8_t kAddressA0PartPinLow = 0x60;   // MCP4725A0, A2 A1 = 00, A0 pin low
constexpr uint8_t kAddressA0PartPinHigh = 0x61;  // MCP4725A0, A0 pin high
constexpr uint8_t kAddressA1PartPinLow = 0x62;   // MCP4725A1, A2 A1 = 01
constexpr uint8_t kAddressA1PartPinHigh = 0x63;
constexpr uint8_t kAddressA2PartPinLow = 0x64;  // MCP4725A2, A2 A1 = 10
constexpr uint8_t kAddressA2PartPinHigh = 0x65;
constexpr uint8_t kAddressA3PartPinLow = 0x66;  // MCP4725A3, A2 A1 = 11
constexpr uint8_t kAddressA3PartPinHigh = 0x67;

// Byte 2 of the Fast Mode write (Figure 6-1).
constexpr uint8_t kFastModeCommand = 0x00;  // C2 C1 = 00 in bits 7:6 (Table 6-2)
constexpr uint8_t kFastModeCommandMask = 0xC0;
constexpr uint8_t kFastModePdShift = 4;  // PD1 PD0 in bits 5:4
constexpr uint8_t kFastModePdMask = 0x30;
constexpr uint8_t kFastModeDataHighMask = 0x0F;  // D11..D8 in bits 3:0

constexpr uint16_t kMaxCode = 4095;    // 12 bits, VOUT = VDD * code / 4096
constexpr size_t kFastWriteBytes = 2;  // after the address byte
// Write DAC register and EEPROM (Figure 6-2; Table 6-2: C2 C1 C0 = 011): byte 2 = C2 C1 C0 x x
// PD1 PD0 x, byte 3 = D11..D4, byte 4 = D3..D0 x x x x.
constexpr uint8_t kWriteDacAndEepromCommand = 0x60;
constexpr uint8_t kWritePdShift = 1;  // PD1 PD0 in bits 2:1 of byte 2
constexpr size_t kWriteBytes = 3;
// Read (Figure 6-3): 5 bytes. Byte 1 = RDY/BSY POR x x x PD1 PD0 x; bytes 2-3 = the DAC register,
// D11..D4 then D3..D0 x x x x; byte 4 = x PD1 PD0 x D11..D8 of the EEPROM; byte 5 = its D7..D0.
constexpr size_t kReadBytes = 5;
constexpr uint8_t kStatusReady = 0x80;  // RDY/BSY: 1 = no EEPROM write in progress
constexpr uint8_t kStatusPor = 0x40;    // POR: 1 = the device has finished its power-on reset
// The EEPROM write time: 50 ms at most (Table 1-1, "EEPROM Write Time" TWRITE, 25 ms typical).
// While it runs the device ignores every write command (§5.6).
constexpr uint32_t kEepromWriteMaxUs = 50000;
// Factory EEPROM (Table 5-3): D11 = 1, all else 0, i.e. mid-scale, 0.5 * VDD at power-up.
constexpr uint16_t kFactoryEepromCode = 0x800;

}  // namespace mcp4725

// Power-down selection; the enumerator value is the PD1 PD0 code.
enum class Mcp4725PowerDown : uint8_t {
  kNormal = 0,        // 00: output amplifier on
  kPulldown1k = 1,    // 01: VOUT to ground through 1 kOhm
  kPulldown100k = 2,  // 10: through 100 kOhm
  kPulldown500k = 3,  // 11: through 500 kOhm
  kCount
};

const char* mcp4725PowerDownName(Mcp4725PowerDown mode);  // "normal", "pulldown_1k", ...

// Encodes a Fast Mode write of `code` (clamped to 0..4095) with power-down bits `mode` into
// out[0..1]. Returns kInvalidArgument for an invalid mode or null pointer. `*clamped` (may be
// null) says whether `code` was outside 0..4095.
Status mcp4725EncodeFastWrite(int32_t code, Mcp4725PowerDown mode, uint8_t out[mcp4725::kFastWriteBytes],
                              bool* clamped) PNEUMARC_NODISCARD;

// What a read returns (Figure 6-3).
struct Mcp4725Readback {
  bool ready;  // no EEPROM write in progress
  bool por;    // power-on reset complete
  Mcp4725PowerDown powerDown;
  uint16_t dacCode;
  Mcp4725PowerDown eepromPowerDown;  // loaded into the DAC at every power-up
  uint16_t eepromCode;
};

class Mcp4725 {
 public:
  Mcp4725(I2cBus& bus, uint8_t address) : bus_(bus), address_(address) {}

  // Sets the output (normal mode) to `code`, clamped to 0..4095; a clamp is counted and
  // reported by lastClamped(). Returns the bus status (kNack when the DAC does not answer).
  Status write(int32_t code) PNEUMARC_NODISCARD;

  // Powers the output amplifier down with the given pull-down and loads code 0, so that
  // leaving power-down (a later write) never jumps back to a stale pressure.
  // kInvalidArgument for kNormal (use write) or an invalid mode.
  Status powerDown(Mcp4725PowerDown mode) PNEUMARC_NODISCARD;

  // Reads the status, the DAC register and the EEPROM (5 bytes).
  Status readBack(Mcp4725Readback* out) PNEUMARC_NODISCARD;

  // Writes `code` (normal mode) to the DAC register and the EEPROM, so that the device powers
  // up at `code`. The EEPROM write then runs for up to kEepromWriteMaxUs, during which the
  // device ignores writes. Rated for 1 million writes (Table 1-1): call it only when the
  // EEPROM holds something else.
  Status writeDacAndEeprom(uint16_t code) PNEUMARC_NODISCARD;

  uint8_t address() const { return address_; }
  // The code last acknowledged by the device (after clamping); 0 before the first success.
  uint16_t lastCode() const { return lastCode_; }
  bool lastClamped() const { return lastClamped_; }
  uint32_t nacks() const { return nacks_; }
  uint32_t busErrors() const { return busErrors_; }  // kBusError and kTimeout from the bus
  uint32_t clamps() const { return clamps_; }

 private:
  Status send(int32_t code, Mcp4725PowerDown mode) PNEUMARC_NODISCARD;
  // Counts a bus status (NACK, or any other failure) and hands it back.
  Status counted(Status s);

  I2cBus& bus_;
  uint8_t address_;
  uint16_t lastCode_ = 0;
  bool lastClamped_ = false;
  uint32_t nacks_ = 0;
  uint32_t busErrors_ = 0;
  uint32_t clamps_ = 0;
};

}  // namespace pneumarc
