#include "link.h"

#include "crc16.h"

namespace pneumarc {

namespace {
const char* const kFrameErrorNames[] = {"ok", "framing", "crc", "length", "type"};
static_assert(sizeof(kFrameErrorNames) / sizeof(kFrameErrorNames[0]) == static_cast<unsigned>(FrameError::kCount),
              "kFrameErrorNames must list every FrameError");
}  // namespace

const char* frameErrorName(FrameError e) {
  const unsigned i = static_cast<unsigned>(e);
  return i < static_cast<unsigned>(FrameError::kCount) ? kFrameErrorNames[i] : "unknown";
}

FrameError parseFrame(const uint8_t* frame, size_t len, bool acceptHostTypes, ParsedFrame* out) {
  if (len < wire::kHeaderSize + wire::kCrcSize) return FrameError::kLength;
  const size_t bodyLen = len - wire::kCrcSize;
  const uint16_t sent = static_cast<uint16_t>(frame[bodyLen] | (frame[bodyLen + 1] << 8));
  if (crc16(frame, bodyLen) != sent) return FrameError::kCrc;
  wire::decodeHeader(frame, &out->header);
  const int expected = wire::payloadSize(out->header.type);
  if (expected < 0 || wire::isHostFrame(out->header.type) != acceptHostTypes) return FrameError::kType;
  if (bodyLen - wire::kHeaderSize != static_cast<size_t>(expected)) return FrameError::kLength;
  out->payload = frame + wire::kHeaderSize;
  out->payloadLen = static_cast<size_t>(expected);
  return FrameError::kOk;
}

size_t buildFrame(const wire::Header& header, const uint8_t* payload, size_t payloadLen, uint8_t* out) {
  uint8_t body[wire::kMaxFrameBytes];
  const size_t bodyLen = wire::kHeaderSize + payloadLen;
  if (bodyLen + wire::kCrcSize > sizeof body) return 0;
  wire::encodeHeader(header, body);
  for (size_t i = 0; i < payloadLen; ++i) body[wire::kHeaderSize + i] = payload[i];
  return finishFrame(body, bodyLen, out, kMaxWireFrameBytes);
}

size_t finishFrame(uint8_t* body, size_t bodyLen, uint8_t* out, size_t outCap) {
  if (bodyLen + wire::kCrcSize > wire::kMaxFrameBytes || outCap == 0) return 0;
  const uint16_t crc = crc16(body, bodyLen);
  body[bodyLen] = static_cast<uint8_t>(crc & 0xFF);
  body[bodyLen + 1] = static_cast<uint8_t>(crc >> 8);
  const size_t n = cobsEncode(body, bodyLen + wire::kCrcSize, out, outCap - 1);
  if (n == 0) return 0;
  out[n] = 0;
  return n + 1;
}

}  // namespace pneumarc
