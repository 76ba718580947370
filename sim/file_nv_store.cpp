// The native board's EEPROM in a file (file_nv_store.h).
#include "file_nv_store.h"

#include <stdio.h>

namespace pneumarc_sim {

FileNvStore::FileNvStore(const char* path, pneumarc::Clock* clock) : clock_(clock) {
  eeprom_file_open(&file_, path, kSize);  // a failure leaves file_.error set, which error() reports
}

bool FileNvStore::ready() {
  if (busy_ && clock_ != nullptr && clock_->nowUs() - write_started_us_ < kWriteUs) return false;
  busy_ = false;
  return true;
}

uint8_t FileNvStore::read(uint16_t addr) {
  if (addr >= file_.size) {
    if (error() == nullptr) {
      snprintf(file_.error, sizeof file_.error, "the firmware read EEPROM address %u of a %zu-byte EEPROM",
               static_cast<unsigned>(addr), file_.size);
    }
    return 0xFF;
  }
  if (!ready() && error() == nullptr) {
    snprintf(file_.error, sizeof file_.error,
             "the firmware read EEPROM address %u while a byte was still being written (NvStore::read before "
             "ready())",
             static_cast<unsigned>(addr));
  }
  return file_.bytes[addr];
}

void FileNvStore::write(uint16_t addr, uint8_t value) {
  if (error() != nullptr) return;
  if (addr >= file_.size) {
    snprintf(file_.error, sizeof file_.error, "the firmware wrote EEPROM address %u of a %zu-byte EEPROM",
             static_cast<unsigned>(addr), file_.size);
    return;
  }
  if (!ready()) {
    snprintf(file_.error, sizeof file_.error,
             "the firmware wrote EEPROM address %u while the byte before was still being written "
             "(NvStore::write before ready())",
             static_cast<unsigned>(addr));
    return;
  }
  eeprom_file_store(&file_, addr, &value, 1);
  ++writes_;
  if (clock_ != nullptr) {
    busy_ = true;
    write_started_us_ = clock_->nowUs();
  }
}

}  // namespace pneumarc_sim
