#include "mcp4725.h"

namespace pneumarc {

namespace {

const char* const kPowerDownNames[] = {"normal", "pulldown_1k", "pulldown_100k", "pulldown_500k"};
static_assert(sizeof(kPowerDownNames) / sizeof(kPowerDownNames[0]) == static_cast<unsigned>(Mcp4725PowerDown::kCount),
              "kPowerDownNames must list every Mcp4725PowerDown");

bool powerDownValid(Mcp4725PowerDown mode) {
  return static_cast<uint8_t>(mode) < static_cast<uint8_t>(Mcp4725PowerDown::kCount);
}

}  // namespace

const char* mcp4725PowerDownName(Mcp4725PowerDown mode) {
  return powerDownValid(mode) ? kPowerDownNames[static_cast<uint8_t>(mode)] : "unknown";
}

Status mcp4725EncodeFastWrite(int32_t code, Mcp4725PowerDown mode, uint8_t out[mcp4725::kFastWriteBytes],
                              bool* clamped) {
  if (!powerDownValid(mode) || out == nullptr) return Status::kInvalidArgument;
  uint16_t c = 0;
  bool wasClamped = false;
  if (code < 0) {
    wasClamped = true;
  } else if (code > static_cast<int32_t>(mcp4725::kMaxCode)) {
    c = mcp4725::kMaxCode;
    wasClamped = true;
  } else {
    c = static_cast<uint16_t>(code);
  }
  out[0] = static_cast<uint8_t>(mcp4725::kFastModeCommand |
                                ((static_cast<uint8_t>(mode) << mcp4725::kFastModePdShift) & mcp4725::kFastModePdMask) |
                                ((c >> 8) & mcp4725::kFastModeDataHighMask));
  out[1] = static_cast<uint8_t>(c & 0xFF);
  if (clamped != nullptr) *clamped = wasClamped;
  return Status::kOk;
}

Status Mcp4725::send(int32_t code, Mcp4725PowerDown mode) {
  uint8_t frame[mcp4725::kFastWriteBytes];
  bool clamped = false;
  const Status valid = mcp4725EncodeFastWrite(code, mode, frame, &clamped);
  if (valid != Status::kOk) return valid;
  lastClamped_ = clamped;
  if (clamped) ++clamps_;
  const Status s = bus_.write(address_, frame, sizeof frame);
  if (s == Status::kNack) {
    ++nacks_;
  } else if (s != Status::kOk) {
    ++busErrors_;
  } else {
    lastCode_ = static_cast<uint16_t>(((frame[0] & mcp4725::kFastModeDataHighMask) << 8) | frame[1]);
  }
  return s;
}

Status Mcp4725::write(int32_t code) { return send(code, Mcp4725PowerDown::kNormal); }

Status Mcp4725::powerDown(Mcp4725PowerDown mode) {
  if (mode == Mcp4725PowerDown::kNormal || !powerDownValid(mode)) return Status::kInvalidArgument;
  return send(0, mode);
}

}  // namespace pneumarc
