#include "cobs.h"

namespace pneumarc {

size_t cobsEncode(const uint8_t* in, size_t len, uint8_t* out, size_t cap) {
  if (cap < cobsMaxEncodedSize(len)) return 0;
  size_t codeAt = 0;  // where the current block's code byte goes
  size_t w = 1;
  uint8_t code = 1;
  for (size_t r = 0; r < len; ++r) {
    if (in[r] == 0) {
      out[codeAt] = code;
      codeAt = w++;
      code = 1;
      continue;
    }
    out[w++] = in[r];
    // A full block of 254 data bytes ends without an implied zero; open a new block only
    // if more input follows, so a 254-byte run encodes without a trailing 0x01.
    if (++code == 0xFF && r + 1 < len) {
      out[codeAt] = code;
      codeAt = w++;
      code = 1;
    }
  }
  out[codeAt] = code;
  return w;
}

Status cobsDecode(const uint8_t* in, size_t len, uint8_t* out, size_t cap, size_t* outLen) {
  size_t r = 0;
  size_t w = 0;
  while (r < len) {
    const uint8_t code = in[r++];
    if (code == 0) return Status::kInvalidArgument;
    const size_t run = static_cast<size_t>(code) - 1;
    if (r + run > len) return Status::kInvalidArgument;
    if (w + run > cap) return Status::kInvalidArgument;
    for (size_t i = 0; i < run; ++i) {
      const uint8_t b = in[r++];
      if (b == 0) return Status::kInvalidArgument;
      out[w++] = b;
    }
    // A block shorter than 254 data bytes stands for a zero, except at the very end.
    if (code != 0xFF && r < len) {
      if (w >= cap) return Status::kInvalidArgument;
      out[w++] = 0;
    }
  }
  *outLen = w;
  return Status::kOk;
}

}  // namespace pneumarc
