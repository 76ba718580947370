// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR.
// Check value over the ASCII bytes "123456789" is 0x29B1.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace pneumarc {

constexpr uint16_t kCrc16Init = 0xFFFF;

// Folds `len` bytes into `crc`; start with kCrc16Init.
uint16_t crc16Update(uint16_t crc, const uint8_t* data, size_t len);

inline uint16_t crc16(const uint8_t* data, size_t len) { return crc16Update(kCrc16Init, data, len); }

}  // namespace pneumarc
