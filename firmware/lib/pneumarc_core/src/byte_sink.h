// Where outgoing link bytes go. The Arduino layer implements it over Serial without
// blocking: `availableForWrite()` says how many bytes `write()` accepts right now.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace pneumarc {

class ByteSink {
 public:
  virtual size_t availableForWrite() = 0;
  // Writes at most `len` bytes; returns how many were taken.
  virtual size_t write(const uint8_t* data, size_t len) = 0;

 protected:
  ~ByteSink() = default;
};

}  // namespace pneumarc
