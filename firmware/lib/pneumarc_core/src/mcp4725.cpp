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

Status Mcp4725::counted(Status s) {
  if (s == Status::kNack) {
    ++nacks_;
  } else if (s != Status::kOk) {
    ++busErrors_;
  }
  return s;
}

Status Mcp4725::send(int32_t code, Mcp4725PowerDown mode) {
  uint8_t frame[mcp4725::kFastWriteBytes];
  bool clamped = false;
  const Status valid = mcp4725EncodeFastWrite(code, mode, frame, &clamped);
  if (valid != Status::kOk) return valid;
  lastClamped_ = clamped;
  if (clamped) ++clamps_;
  const Status s = counted(bus_.write(address_, frame, sizeof frame));
  if (s == Status::kOk) {
    lastCode_ = static_cast<uint16_t>(((frame[0] & mcp4725::kFastModeDataHighMask) << 8) | frame[1]);
  }
  return s;
}

Status Mcp4725::write(int32_t code) { return send(code, Mcp4725PowerDown::kNormal); }

Status Mcp4725::powerDown(Mcp4725PowerDown mode) {
  if (mode == Mcp4725PowerDown::kNormal || !powerDownValid(mode)) return Status::kInvalidArgument;
  return send(0, mode);
}

Status Mcp4725::readBack(Mcp4725Readback* out) {
  if (out == nullptr) return Status::kInvalidArgument;
  uint8_t b[mcp4725::kReadBytes];
  const Status s = counted(bus_.read(address_, b, sizeof b));
  if (s != Status::kOk) return s;
  out->ready = (b[0] & mcp4725::kStatusReady) != 0;
  out->por = (b[0] & mcp4725::kStatusPor) != 0;
  out->powerDown = static_cast<Mcp4725PowerDown>((b[0] >> 1) & 0x03);
  out->dacCode = static_cast<uint16_t>((b[1] << 4) | (b[2] >> 4));
  out->eepromPowerDown = static_cast<Mcp4725PowerDown>((b[3] >> 5) & 0x03);
  out->eepromCode = static_cast<uint16_t>(((b[3] & 0x0F) << 8) | b[4]);
  return Status::kOk;
}

Status Mcp4725::writeDacAndEeprom(uint16_t code) {
  if (code > mcp4725::kMaxCode) return Status::kInvalidArgument;
  const uint8_t frame[mcp4725::kWriteBytes] = {
      static_cast<uint8_t>(mcp4725::kWriteDacAndEepromCommand |
                           (static_cast<uint8_t>(Mcp4725PowerDown::kNormal) << mcp4725::kWritePdShift)),
      static_cast<uint8_t>(code >> 4), static_cast<uint8_t>((code & 0x0F) << 4)};
  const Status s = counted(bus_.write(address_, frame, sizeof frame));
  if (s == Status::kOk) lastCode_ = code;
  return s;
}

}  // namespace pneumarc
