#include "crc16.h"

#if defined(__AVR__)
#include <util/crc16.h>
#endif

namespace pneumarc {

uint16_t crc16Update(uint16_t crc, const uint8_t* data, size_t len) {
  for (size_t i = 0; i < len; ++i) {
#if defined(__AVR__)
    // avr-libc's hand-written xmodem step is the same polynomial without reflection;
    // seeded with 0xFFFF it is CCITT-FALSE, at about a third of the bitwise loop's cycles.
    crc = _crc_xmodem_update(crc, data[i]);
#else
    crc ^= static_cast<uint16_t>(data[i]) << 8;
    for (uint8_t bit = 0; bit < 8; ++bit) {
      crc = (crc & 0x8000u) ? static_cast<uint16_t>((crc << 1) ^ 0x1021u) : static_cast<uint16_t>(crc << 1);
    }
#endif
  }
  return crc;
}

}  // namespace pneumarc
