// A fake I2C bus for host tests: records every transaction (address, bytes written or read,
// result, time), routes it to a fake device attached at that address, and fails on demand —
// a NACK from a given address, or any status on the n-th transaction. An address with no
// device attached NACKs, as on a real bus (and in simavr).
//
// Optionally advances a FakeClock by each transaction's transfer time (bytes, address
// included, x 9 SCL periods at busHz, plus a per-transaction overhead), so that timing tests
// see the bus as busy as it would be.
#pragma once

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include <map>
#include <ostream>
#include <set>
#include <string>
#include <vector>

#include "fake_clock.h"
#include "i2c_bus.h"
#include "status.h"

namespace pneumarc {
namespace fake {

class FakeI2cDevice {
 public:
  virtual ~FakeI2cDevice() = default;
  // One whole transaction addressed to the device; return kNack to refuse it.
  virtual Status onWrite(const uint8_t* data, size_t len) = 0;
  virtual Status onRead(uint8_t* data, size_t len) = 0;
};

struct I2cTransaction {
  enum class Kind : uint8_t { kWrite, kRead };
  Kind kind;
  uint8_t addr;
  std::vector<uint8_t> bytes;  // written, or read back (0xFF when the read failed)
  Status result;
  uint32_t atUs;  // clock at the start of the transaction (0 without a clock)

  bool operator==(const I2cTransaction& o) const {  // compares what went over the wire
    return kind == o.kind && addr == o.addr && bytes == o.bytes && result == o.result;
  }
};

inline I2cTransaction wr(uint8_t addr, std::vector<uint8_t> bytes, Status result = Status::kOk) {
  return I2cTransaction{I2cTransaction::Kind::kWrite, addr, bytes, result, 0};
}
inline I2cTransaction rd(uint8_t addr, std::vector<uint8_t> bytes, Status result = Status::kOk) {
  return I2cTransaction{I2cTransaction::Kind::kRead, addr, bytes, result, 0};
}

inline std::string describe(const I2cTransaction& t) {
  std::string s = t.kind == I2cTransaction::Kind::kWrite ? "W " : "R ";
  char buf[16];
  snprintf(buf, sizeof buf, "0x%02X", t.addr);
  s += buf;
  s += " [";
  for (size_t i = 0; i < t.bytes.size(); ++i) {
    snprintf(buf, sizeof buf, i ? " %02X" : "%02X", t.bytes[i]);
    s += buf;
  }
  s += "] ";
  s += statusName(t.result);
  return s;
}

// googletest prints this when two transaction lists differ.
inline void PrintTo(const I2cTransaction& t, std::ostream* os) { *os << describe(t); }

class FakeI2cBus : public I2cBus {
 public:
  void attach(uint8_t addr, FakeI2cDevice* device) { devices_[addr] = device; }
  void detach(uint8_t addr) { devices_.erase(addr); }

  // Every transaction to `addr` is NACKed (address not acknowledged) until cleared.
  void nackAddress(uint8_t addr, bool nack = true) {
    if (nack) {
      nacked_.insert(addr);
    } else {
      nacked_.erase(addr);
    }
  }

  // Transaction number `n` (0-based, counted from construction over all addresses) fails with
  // `s` without reaching the device.
  void failTransaction(size_t n, Status s) { failAt_[n] = s; }
  // The next transaction from now on fails with `s` (a convenience over failTransaction).
  void failNext(Status s) { failAt_[count_] = s; }

  void modelTransferTime(FakeClock* clock, uint32_t busHz, uint32_t overheadUs) {
    clock_ = clock;
    busHz_ = busHz;
    overheadUs_ = overheadUs;
  }

  Status write(uint8_t addr, const uint8_t* data, size_t len) override {
    I2cTransaction t{I2cTransaction::Kind::kWrite, addr, std::vector<uint8_t>(data, data + len), Status::kOk, now()};
    Status s = injected(addr);
    if (s == Status::kOk) s = devices_.at(addr)->onWrite(data, len);
    t.result = s;
    return finish(t, len);
  }

  Status read(uint8_t addr, uint8_t* data, size_t len) override {
    I2cTransaction t{I2cTransaction::Kind::kRead, addr, {}, Status::kOk, now()};
    Status s = injected(addr);
    if (s == Status::kOk) s = devices_.at(addr)->onRead(data, len);
    if (s != Status::kOk) {
      for (size_t i = 0; i < len; ++i) data[i] = 0xFF;  // a released SDA reads as ones
    }
    t.bytes.assign(data, data + len);
    t.result = s;
    return finish(t, len);
  }

  const std::vector<I2cTransaction>& log() const { return log_; }
  void clearLog() { log_.clear(); }
  size_t transactionCount() const { return count_; }  // since construction, not reset by clearLog

 private:
  uint32_t now() const { return clock_ != nullptr ? clock_->nowUs() : 0; }

  Status injected(uint8_t addr) {
    const auto it = failAt_.find(count_);
    if (it != failAt_.end()) return it->second;
    if (nacked_.count(addr) != 0 || devices_.count(addr) == 0) return Status::kNack;
    return Status::kOk;
  }

  Status finish(const I2cTransaction& t, size_t len) {
    log_.push_back(t);
    ++count_;
    if (clock_ != nullptr && busHz_ != 0) {
      const uint64_t bits = static_cast<uint64_t>(len + 1) * 9;
      clock_->advance(static_cast<uint32_t>((bits * 1000000 + busHz_ - 1) / busHz_) + overheadUs_);
    }
    return t.result;
  }

  std::map<uint8_t, FakeI2cDevice*> devices_;
  std::set<uint8_t> nacked_;
  std::map<size_t, Status> failAt_;
  std::vector<I2cTransaction> log_;
  size_t count_ = 0;
  FakeClock* clock_ = nullptr;
  uint32_t busHz_ = 0;
  uint32_t overheadUs_ = 0;
};

}  // namespace fake
}  // namespace pneumarc
