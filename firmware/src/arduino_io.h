// The thin Arduino layer: the core's I2C bus, byte sink and clock over Wire, Serial and
// micros(). Nothing else in the firmware touches Arduino.h.
#pragma once

#include <Arduino.h>
#include <Wire.h>

#include "byte_sink.h"
#include "clock.h"
#include "i2c_bus.h"

namespace pneumarc {

class WireBus : public I2cBus {
 public:
  // 400 kHz fast mode: both the ADS1115 and the MCP4725 support it (their datasheets'
  // I2C timing tables). A stuck bus gives up after kWireTimeoutUs and resets the TWI.
  static constexpr uint32_t kClockHz = 400000;
  static constexpr uint32_t kWireTimeoutUs = 2000;

  void begin();
  Status write(uint8_t addr, const uint8_t* data, size_t len) override;
  Status read(uint8_t addr, uint8_t* data, size_t len) override;
};

class SerialSink : public ByteSink {
 public:
  explicit SerialSink(HardwareSerial& port) : port_(port) {}
  size_t availableForWrite() override;
  size_t write(const uint8_t* data, size_t len) override;

 private:
  HardwareSerial& port_;
};

class MicrosClock : public Clock {
 public:
  uint32_t nowUs() override { return micros(); }
};

}  // namespace pneumarc
