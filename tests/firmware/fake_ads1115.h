// Behavioural model of a TI ADS1115 in single-shot mode, for host tests, written from the
// datasheet (SBAS444D) independently of the driver: it uses none of the driver's constants.
//
//   - Pointer register (Address Pointer Register Field Descriptions): a 1-byte write sets it,
//     a 3-byte write sets it and writes that register MSB first. Bits 7:2 must be 0.
//   - Config register, reset 8583h. Writing OS=1 while powered down starts one conversion of
//     the MUX input with the DR data rate; while it runs, OS reads 0; writing OS=1 then has no
//     effect. When it ends, OS reads 1 and the Conversion register holds the result.
//   - Conversion time: 1/DR plus power-up (about 25 us, §9.4.2.1) by default; setSlowest()
//     models a device at the datasheet's -10 % data-rate limit with a 110 us start-up.
//   - Only single-ended MUX codes 100..111 (AINx vs GND) are modelled; anything the driver
//     should never send (continuous mode, odd write lengths, reserved pointer bits,
//     differential MUX codes) is counted in protocolErrors().
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "fake_clock.h"
#include "fake_i2c_bus.h"

namespace pneumarc {
namespace fake {

class FakeAds1115 : public FakeI2cDevice {
 public:
  explicit FakeAds1115(FakeClock& clock) : clock_(clock) {}

  void setInput(uint8_t channel, int16_t counts) { input_[channel & 3] = counts; }
  void setSlowest(bool slow) { slowest_ = slow; }
  void setStuck(bool stuck) { stuck_ = stuck; }         // a started conversion never finishes
  void setExtraDelayUs(uint32_t us) { extraUs_ = us; }  // a device slower than specified
  // Power-on reset, as after a brown-out: Config 8583h, Conversion 0000h.
  void powerOnReset() {
    config_ = 0x0583;
    conversion_ = 0;
    converting_ = false;
    pointer_ = 0;
  }

  int protocolErrors() const { return protocolErrors_; }
  int conversionsStarted() const { return started_; }
  bool converting() {
    update();
    return converting_;
  }
  uint16_t configRegister() {  // as a read would return it
    update();
    return static_cast<uint16_t>((converting_ ? 0x0000 : 0x8000) | config_);
  }

  Status onWrite(const uint8_t* data, size_t len) override {
    update();
    if (len == 0) return Status::kOk;
    if ((data[0] & 0xFC) != 0) ++protocolErrors_;
    pointer_ = data[0] & 0x03;
    if (len == 1) return Status::kOk;
    if (len != 3) {
      ++protocolErrors_;
      return Status::kOk;
    }
    const uint16_t value = static_cast<uint16_t>((data[1] << 8) | data[2]);
    if (pointer_ == 1) writeConfig(value);
    if (pointer_ == 0) ++protocolErrors_;  // the Conversion register is read-only
    return Status::kOk;
  }

  Status onRead(uint8_t* data, size_t len) override {
    update();
    if (len != 2) ++protocolErrors_;
    uint16_t value = 0;
    switch (pointer_) {
      case 0:
        value = conversion_;
        break;
      case 1:
        value = static_cast<uint16_t>((converting_ ? 0x0000 : 0x8000) | config_);
        break;
      case 2:
        value = 0x8000;  // Lo_thresh reset value
        break;
      default:
        value = 0x7FFF;  // Hi_thresh reset value
        break;
    }
    for (size_t i = 0; i < len; ++i) data[i] = static_cast<uint8_t>(i % 2 == 0 ? value >> 8 : value & 0xFF);
    return Status::kOk;
  }

 private:
  void writeConfig(uint16_t value) {
    if ((value & 0x0100) == 0) ++protocolErrors_;  // MODE = 0: continuous, not modelled
    const bool start = (value & 0x8000) != 0 && !converting_;
    config_ = value & 0x7FFF;  // OS is not stored; it reads back the device's state
    if (!start) return;
    const uint8_t mux = (value >> 12) & 0x07;
    if (mux < 4) ++protocolErrors_;  // differential inputs: not modelled
    latched_ = input_[mux & 3];
    converting_ = true;
    ++started_;
    doneAtUs_ = clock_.nowUs() + conversionUs((value >> 5) & 0x07) + extraUs_;
  }

  uint32_t conversionUs(uint8_t dr) const {
    static const uint32_t kSps[8] = {8, 16, 32, 64, 128, 250, 475, 860};  // DR[2:0] 000..111
    const uint32_t sps = kSps[dr];
    if (slowest_) return (10000000 + 9 * sps - 1) / (9 * sps) + 110;  // 1 / (0.9 DR) + start-up
    return (1000000 + sps - 1) / sps + 25;
  }

  void update() {
    if (converting_ && !stuck_ && static_cast<int32_t>(clock_.nowUs() - doneAtUs_) >= 0) {
      converting_ = false;
      conversion_ = static_cast<uint16_t>(latched_);
    }
  }

  FakeClock& clock_;
  int16_t input_[4] = {};
  int16_t latched_ = 0;
  uint16_t config_ = 0x0583;  // bits 14:0 of the reset value 8583h
  uint16_t conversion_ = 0;
  uint8_t pointer_ = 0;
  bool converting_ = false;
  bool slowest_ = false;
  bool stuck_ = false;
  uint32_t doneAtUs_ = 0;
  uint32_t extraUs_ = 0;
  int protocolErrors_ = 0;
  int started_ = 0;
};

}  // namespace fake
}  // namespace pneumarc
