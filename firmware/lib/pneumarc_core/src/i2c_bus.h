// The narrow I2C interface the drivers talk through. The Arduino layer implements it over
// Wire; tests implement it with a fake that records transactions and fails on demand.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "status.h"

namespace pneumarc {

class I2cBus {
 public:
  // Writes `len` bytes to the 7-bit address `addr` in one transaction (START, address+W,
  // data, STOP). Returns kOk, kNack (address or data not acknowledged), kTimeout or kBusError.
  virtual Status write(uint8_t addr, const uint8_t* data, size_t len) PNEUMARC_NODISCARD = 0;
  // Reads `len` bytes from `addr` in one transaction (START, address+R, data, STOP).
  virtual Status read(uint8_t addr, uint8_t* data, size_t len) PNEUMARC_NODISCARD = 0;

 protected:
  ~I2cBus() = default;
};

}  // namespace pneumarc
