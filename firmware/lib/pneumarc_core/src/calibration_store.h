// The sensor calibration record in the board's EEPROM (shared/eeprom_layout.md): checks it,
// reads a channel, and writes a channel, the seal (commit) or the erase a byte at a time.
//
// Nothing here waits for the EEPROM and nothing keeps a copy of the record (78 bytes the Uno
// does not have): a write is queued (at most 12 bytes) and poll() starts the next byte each
// time the store is ready(), so the tick keeps its slots while a record is written (3.4 ms per
// byte on the ATmega). Until the queue has landed and the record has been checked again,
// busy() is true and every read or write is refused with kBusy (storage_busy on the wire).
#pragma once

#include <stdint.h>

#include "nv_store.h"
#include "status.h"
#include "wire_format.h"

namespace pneumarc {

// shared/eeprom_layout.md, layout version 1. Offsets from the record's start (address 0).
namespace calibration_record {
constexpr uint16_t kAddress = 0;
constexpr uint8_t kMagic0 = 0x50;  // 'P'
constexpr uint8_t kMagic1 = 0x43;  // 'C'
constexpr uint8_t kLayoutVersion = 1;
constexpr uint8_t kChannelCount = 8;  // P1..P5, then the segment sensors of segments 2..4
constexpr uint16_t kVersionOffset = 2;
constexpr uint16_t kCountOffset = 3;
constexpr uint16_t kSerialOffset = 4;
constexpr uint16_t kUnixSOffset = 8;
constexpr uint16_t kChannelsOffset = 12;
constexpr uint16_t kChannelBytes = 8;  // offset_mcounts (i32), gain_npsi_per_count (u32)
constexpr uint16_t kCrcOffset = kChannelsOffset + kChannelCount * kChannelBytes;  // 76
constexpr uint16_t kSize = kCrcOffset + 2;                                        // 78
static_assert(kCrcOffset == 76 && kSize == 78, "shared/eeprom_layout.md: the CRC at 76, 78 bytes");
}  // namespace calibration_record

class CalibrationStore {
 public:
  explicit CalibrationStore(NvStore& nv) : nv_(nv) {}

  // Reads and checks the record (at boot, and by poll() after a write). Its status, serial,
  // date and CRC are kept for the info frame.
  void validate();
  // Starts the next queued byte when the store is ready; once all have landed, checks the
  // record again. Inline, one test when nothing is queued: call it from every poll.
  void poll() {
    if (writing_) step();
  }
  // True from a queued write until it has landed and the record has been checked again.
  bool busy() const { return writing_; }
  // Bytes still to write (the storage_busy error's detail).
  uint8_t bytesLeft() const;

  wire::CalibrationStatus status() const { return status_; }
  // Of the last checked record; 0 unless it was valid.
  uint32_t serial() const { return serial_; }
  uint32_t unixS() const { return unixS_; }
  uint16_t crc() const { return crc_; }

  // One channel as stored, with the record's serial, date and status (calibration frame).
  // kInvalidArgument for a channel >= 8; kBusy while busy().
  Status readChannel(uint8_t channel, wire::Calibration* out) PNEUMARC_NODISCARD;
  // Queues the channel's 8 bytes (the record then reads corrupt until commit()).
  // kInvalidArgument for a channel >= 8; kBusy while busy().
  Status writeChannel(uint8_t channel, int32_t offsetMcounts, uint32_t gainNpsiPerCount) PNEUMARC_NODISCARD;
  // Queues magic, version, count, serial and date, then the CRC of that header and of the
  // channels the EEPROM holds. kBusy while busy(). kInvalidArgument, with the channel in
  // *unsetChannel when given, if a channel was never written (its 8 bytes all 0xFF, as erased:
  // a gain of 4.29 psi/count that a valid record would pass off as fitted).
  Status commit(uint32_t serial, uint32_t unixS, uint8_t* unsetChannel = nullptr) PNEUMARC_NODISCARD;
  // Queues 0xFF over the magic (the record then reads missing). kBusy while busy().
  Status erase() PNEUMARC_NODISCARD;

 private:
  static constexpr uint8_t kQueueBytes = calibration_record::kChannelsOffset;  // commit's header, the longest run

  // CRC-16/CCITT-FALSE over the record's bytes 0..75: the first `headLen` from `head`, the
  // rest as the EEPROM holds them.
  uint16_t recordCrc(const uint8_t* head, uint8_t headLen);
  uint32_t readU32(uint16_t addr);
  void step();                             // poll() while writing
  void queue(uint16_t addr, uint8_t len);  // queue_[0..len) goes to addr.. from the next poll

  NvStore& nv_;
  uint8_t queue_[kQueueBytes] = {};
  uint8_t queueAddr_ = 0;  // the record lies in the first 256 bytes
  uint8_t queueLen_ = 0;
  uint8_t queuePos_ = 0;
  bool crcQueued_ = false;  // commit: the CRC's two bytes follow the header
  bool writing_ = false;
  uint16_t commitCrc_ = 0;
  wire::CalibrationStatus status_ = wire::CalibrationStatus::kMissing;
  uint32_t serial_ = 0;
  uint32_t unixS_ = 0;
  uint16_t crc_ = 0;
};

}  // namespace pneumarc
