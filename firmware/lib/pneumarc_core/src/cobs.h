// Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999). Frames on the link are
// COBS-encoded and end with a single 0x00 delimiter, which never occurs inside a frame.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "status.h"

namespace pneumarc {

// Largest encoding of `n` bytes: one code byte per started block of 254, plus one.
constexpr size_t cobsMaxEncodedSize(size_t n) { return n + n / 254 + 1; }

// Encodes `len` bytes into `out` (capacity `cap`), without the trailing delimiter.
// Returns the encoded length, or 0 when `cap` is too small. For `len` < 254, `in` may be
// `out + 1` (encoding in place): each data byte then stays where it is, and a code byte is
// written only over input already read.
size_t cobsEncode(const uint8_t* in, size_t len, uint8_t* out, size_t cap);

// Decodes one frame (delimiter already removed) into `out`. Accepts both encodings of a
// 254-byte run (with and without a trailing 0x01 code). `out` may equal `in` (decoding in
// place): the output never overtakes the input. Returns kInvalidArgument for a zero
// byte inside the frame, a code running past the end, or an output longer than `cap`.
Status cobsDecode(const uint8_t* in, size_t len, uint8_t* out, size_t cap, size_t* outLen) PNEUMARC_NODISCARD;

}  // namespace pneumarc
