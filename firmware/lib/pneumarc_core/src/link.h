// Framing of the serial link: frame = COBS(header || payload || CRC16-LE) || 0x00.
// The layout of every frame lives in shared/wire_format.json (see wire_format.h).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "byte_sink.h"
#include "cobs.h"
#include "wire_format.h"

namespace pneumarc {

// Why a received frame was dropped. The firmware counts each kind and never acts on it.
enum class FrameError : uint8_t {
  kOk = 0,
  kFraming,  // bad COBS, or longer than wire::kMaxFrameBytes
  kCrc,
  kLength,   // shorter than a header + CRC, or payload length not that of its type
  kType,     // unknown type, or a type the receiver does not accept
  kCount
};
const char* frameErrorName(FrameError e);

struct ParsedFrame {
  wire::Header header;
  const uint8_t* payload;  // points into the decoder's buffer; valid until the next byte
  size_t payloadLen;
};

// Checks a COBS-decoded frame. `acceptHostTypes`: the firmware takes only host frames,
// a host-side decoder only device frames.
FrameError parseFrame(const uint8_t* frame, size_t len, bool acceptHostTypes, ParsedFrame* out);

// Accumulates link bytes until a 0x00 delimiter, then decodes and checks the frame.
class FrameReader {
 public:
  explicit FrameReader(bool acceptHostTypes) : acceptHostTypes_(acceptHostTypes) {}

  enum class Result : uint8_t { kNone, kFrame, kError };
  // Feeds one byte. kFrame: `frame()` holds a valid frame. kError: `error()` says why one
  // was dropped. Bytes after an overlong frame are discarded up to the next delimiter.
  Result feed(uint8_t byte);
  const ParsedFrame& frame() const { return frame_; }
  FrameError error() const { return error_; }

 private:
  static constexpr size_t kEncodedCap = cobsMaxEncodedSize(wire::kMaxFrameBytes);
  uint8_t encoded_[kEncodedCap];
  uint8_t decoded_[wire::kMaxFrameBytes];
  size_t len_ = 0;
  bool overflow_ = false;
  bool acceptHostTypes_;
  ParsedFrame frame_{};
  FrameError error_ = FrameError::kOk;
};

// Largest wire size of one frame: COBS of the longest frame plus the delimiter.
constexpr size_t kMaxWireFrameBytes = cobsMaxEncodedSize(wire::kMaxFrameBytes) + 1;

// Builds one wire frame into `out` (capacity at least kMaxWireFrameBytes). Returns its size.
size_t buildFrame(const wire::Header& header, const uint8_t* payload, size_t payloadLen, uint8_t* out);

// Outgoing bytes wait here until the serial port can take them, so the tick never blocks on
// the UART. Frames are queued whole or not at all (dropped and counted).
template <size_t kCapacity>
class TxQueue {
 public:
  // Queues `len` bytes as one unit; false (and nothing queued) when they do not fit.
  bool push(const uint8_t* data, size_t len) {
    if (len > kCapacity - count_) return false;
    for (size_t i = 0; i < len; ++i) {
      buf_[(head_ + count_ + i) % kCapacity] = data[i];
    }
    count_ += len;
    return true;
  }
  // Moves as many bytes as the sink accepts right now.
  void drain(ByteSink& sink) {
    size_t room = sink.availableForWrite();
    while (count_ > 0 && room > 0) {
      size_t run = kCapacity - head_;
      if (run > count_) run = count_;
      if (run > room) run = room;
      const size_t taken = sink.write(buf_ + head_, run);
      if (taken == 0) return;
      head_ = (head_ + taken) % kCapacity;
      count_ -= taken;
      room -= taken;
    }
  }
  size_t size() const { return count_; }
  static constexpr size_t capacity() { return kCapacity; }

 private:
  uint8_t buf_[kCapacity];
  size_t head_ = 0;
  size_t count_ = 0;
};

}  // namespace pneumarc
