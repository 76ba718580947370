// A fake EEPROM for host tests (the core's NvStore): an array, erased to 0xFF, whose byte
// writes take `busyPolls` calls of ready() to land, as the ATmega's 3.4 ms do. reset() is a
// power cut: a write still running is lost, as the datasheet warns ("Preventing EEPROM
// Corruption"), and what had landed stays. Misuse (a write while busy, an address past the end,
// a read while a write runs) is counted, so a test can require that the firmware never does it.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include <vector>

#include "nv_store.h"

namespace pneumarc {
namespace fake {

class FakeNvStore : public NvStore {
 public:
  explicit FakeNvStore(size_t bytes = 1024, int busyPolls = 0) : busyPolls(busyPolls), bytes_(bytes, 0xFF) {}

  size_t size() const override { return bytes_.size(); }
  uint8_t read(uint16_t addr) override {
    if (addr >= bytes_.size()) {
      ++misuse;
      return 0xFF;
    }
    if (running_) ++readsWhileBusy;
    ++reads;
    return bytes_[addr];
  }
  bool ready() override {
    if (running_ && --pollsLeft_ <= 0) land();
    return !running_;
  }
  void write(uint16_t addr, uint8_t value) override {
    if (running_ || addr >= bytes_.size()) {
      ++misuse;
      return;
    }
    ++writes;
    writeLog.push_back(addr);
    pendingAddr_ = addr;
    pendingValue_ = value;
    running_ = true;
    pollsLeft_ = busyPolls;
    if (pollsLeft_ <= 0) land();
  }

  // A power cut: the byte being written is lost (it keeps its old value).
  void reset() { running_ = false; }
  bool writing() const { return running_; }

  std::vector<uint8_t>& bytes() { return bytes_; }
  uint8_t at(size_t addr) const { return bytes_.at(addr); }

  int busyPolls;  // ready() calls a byte write takes to land (0: at once)
  int writes = 0;
  int reads = 0;
  int readsWhileBusy = 0;
  int misuse = 0;
  std::vector<uint16_t> writeLog;  // address of every byte write, in order

 private:
  void land() {
    bytes_[pendingAddr_] = pendingValue_;
    running_ = false;
  }

  std::vector<uint8_t> bytes_;
  bool running_ = false;
  int pollsLeft_ = 0;
  uint16_t pendingAddr_ = 0;
  uint8_t pendingValue_ = 0;
};

}  // namespace fake
}  // namespace pneumarc
