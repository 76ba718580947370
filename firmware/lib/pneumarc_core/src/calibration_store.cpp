#include "calibration_store.h"

#include "crc16.h"

namespace pneumarc {

namespace rec = calibration_record;

namespace {

void putU32(uint8_t* out, uint32_t v) {
  for (uint8_t i = 0; i < 4; ++i) out[i] = static_cast<uint8_t>(v >> (8 * i));
}

}  // namespace

uint32_t CalibrationStore::readU32(uint16_t addr) {
  uint32_t v = 0;
  for (uint8_t i = 0; i < 4; ++i) v |= static_cast<uint32_t>(nv_.read(static_cast<uint16_t>(addr + i))) << (8 * i);
  return v;
}

uint16_t CalibrationStore::recordCrc(const uint8_t* head, uint8_t headLen) {
  uint16_t crc = crc16Update(kCrc16Init, head, headLen);
  for (uint16_t a = headLen; a < rec::kCrcOffset; ++a) {
    const uint8_t b = nv_.read(static_cast<uint16_t>(rec::kAddress + a));
    crc = crc16Update(crc, &b, 1);
  }
  return crc;
}

void CalibrationStore::validate() {
  writing_ = false;
  serial_ = 0;
  unixS_ = 0;
  crc_ = 0;
  if (nv_.size() < rec::kAddress + rec::kSize || nv_.read(rec::kAddress) != rec::kMagic0 ||
      nv_.read(rec::kAddress + 1) != rec::kMagic1) {
    status_ = wire::CalibrationStatus::kMissing;
    return;
  }
  if (nv_.read(rec::kAddress + rec::kVersionOffset) != rec::kLayoutVersion) {
    status_ = wire::CalibrationStatus::kUnsupportedVersion;
    return;
  }
  const uint16_t stored = static_cast<uint16_t>(nv_.read(rec::kAddress + rec::kCrcOffset) |
                                                (nv_.read(rec::kAddress + rec::kCrcOffset + 1) << 8));
  // Layout 1 has 8 channels: a record that says otherwise is not one this firmware wrote.
  if (recordCrc(nullptr, 0) != stored || nv_.read(rec::kAddress + rec::kCountOffset) != rec::kChannelCount) {
    status_ = wire::CalibrationStatus::kCorrupt;
    return;
  }
  status_ = wire::CalibrationStatus::kValid;
  serial_ = readU32(rec::kAddress + rec::kSerialOffset);
  unixS_ = readU32(rec::kAddress + rec::kUnixSOffset);
  crc_ = stored;
}

void CalibrationStore::step() {
  if (!nv_.ready()) return;
  if (queuePos_ == queueLen_ && crcQueued_) {  // the header has landed: the CRC goes last
    crcQueued_ = false;
    queue_[0] = static_cast<uint8_t>(commitCrc_);
    queue_[1] = static_cast<uint8_t>(commitCrc_ >> 8);
    queue(rec::kAddress + rec::kCrcOffset, 2);
  }
  if (queuePos_ < queueLen_) {
    nv_.write(static_cast<uint16_t>(queueAddr_ + queuePos_), queue_[queuePos_]);
    ++queuePos_;
    return;
  }
  validate();  // the last byte has landed (ready() again)
}

uint8_t CalibrationStore::bytesLeft() const {
  return static_cast<uint8_t>(queueLen_ - queuePos_ + (crcQueued_ ? 2 : 0));
}

void CalibrationStore::queue(uint16_t addr, uint8_t len) {
  queueAddr_ = static_cast<uint8_t>(addr);
  queueLen_ = len;
  queuePos_ = 0;
  writing_ = true;
}

Status CalibrationStore::readChannel(uint8_t channel, wire::Calibration* out) {
  if (channel >= rec::kChannelCount) return Status::kInvalidArgument;
  if (writing_) return Status::kBusy;
  const uint16_t at = rec::kAddress + rec::kChannelsOffset + channel * rec::kChannelBytes;
  out->channel = channel;
  out->status = static_cast<uint8_t>(status_);
  out->offsetMcounts = static_cast<int32_t>(readU32(at));
  out->gainNpsiPerCount = readU32(static_cast<uint16_t>(at + 4));
  out->serial = readU32(rec::kAddress + rec::kSerialOffset);
  out->unixS = readU32(rec::kAddress + rec::kUnixSOffset);
  return Status::kOk;
}

Status CalibrationStore::writeChannel(uint8_t channel, int32_t offsetMcounts, uint32_t gainNpsiPerCount) {
  if (channel >= rec::kChannelCount) return Status::kInvalidArgument;
  if (writing_) return Status::kBusy;
  putU32(queue_, static_cast<uint32_t>(offsetMcounts));
  putU32(queue_ + 4, gainNpsiPerCount);
  queue(rec::kAddress + rec::kChannelsOffset + channel * rec::kChannelBytes, rec::kChannelBytes);
  return Status::kOk;
}

Status CalibrationStore::commit(uint32_t serial, uint32_t unixS, uint8_t* unsetChannel) {
  if (writing_) return Status::kBusy;
  for (uint8_t c = 0; c < rec::kChannelCount; ++c) {
    const uint16_t at = rec::kAddress + rec::kChannelsOffset + c * rec::kChannelBytes;
    bool erased = true;
    for (uint8_t i = 0; i < rec::kChannelBytes && erased; ++i) erased = nv_.read(static_cast<uint16_t>(at + i)) == 0xFF;
    if (erased) {
      if (unsetChannel != nullptr) *unsetChannel = c;
      return Status::kInvalidArgument;
    }
  }
  queue_[0] = rec::kMagic0;
  queue_[1] = rec::kMagic1;
  queue_[rec::kVersionOffset] = rec::kLayoutVersion;
  queue_[rec::kCountOffset] = rec::kChannelCount;
  putU32(queue_ + rec::kSerialOffset, serial);
  putU32(queue_ + rec::kUnixSOffset, unixS);
  static_assert(rec::kUnixSOffset + 4 == kQueueBytes, "the header fills the queue");
  // The header as it will be, the channels as the EEPROM holds them (set_calibration wrote
  // them, or an earlier record did): the seal covers what the host reads back.
  commitCrc_ = recordCrc(queue_, kQueueBytes);
  crcQueued_ = true;
  queue(rec::kAddress, kQueueBytes);
  return Status::kOk;
}

Status CalibrationStore::erase() {
  if (writing_) return Status::kBusy;
  queue_[0] = 0xFF;
  queue_[1] = 0xFF;
  queue(rec::kAddress, 2);
  return Status::kOk;
}

}  // namespace pneumarc
