// The narrow non-volatile storage interface (the board's EEPROM) the calibration record
// lives in (shared/eeprom_layout.md). The Arduino layer implements it over avr/eeprom.h;
// the virtual rig over a file; tests over an array. Writes never block: a byte write may
// start only when ready() says so, and the byte reads back once ready() is true again
// (the ATmega's EEPROM takes 3.4 ms per byte, datasheet "EEPROM Write" / Table 8-2).
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace pneumarc {

class NvStore {
 public:
  // Bytes of storage: 1024 on the ATmega328P, 4096 on the ATmega2560.
  virtual size_t size() const = 0;
  // The byte at `addr` (< size()); an erased byte reads 0xFF. Call it only when ready(): the
  // ATmega cannot read its EEPROM while a write runs, and avr-libc's read waits for it.
  virtual uint8_t read(uint16_t addr) = 0;
  // True when no byte write is running, so write() may start one.
  virtual bool ready() = 0;
  // Starts writing `value` at `addr` (< size()); only when ready().
  virtual void write(uint16_t addr, uint8_t value) = 0;

 protected:
  ~NvStore() = default;
};

}  // namespace pneumarc
