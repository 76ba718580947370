// The native board's EEPROM (firmware/lib/pneumarc_core/src/nv_store.h) kept in a file
// (eeprom_file.h): 4096 bytes as on the ATmega2560, erased (0xFF) while the file does not
// exist, each byte written through to the file as the firmware writes it, so the calibration
// record (shared/eeprom_layout.md) survives a power cycle, a reflash and a restart.
//
// A byte write takes kWriteUs of the board's clock, as on the ATmega (3.4 ms, datasheet "EEPROM
// Write" / Table 8-2): ready() is false until it is done. A read or a write that does not wait
// for ready() (nv_store.h: the ATmega cannot read its EEPROM while a write runs), or a write the
// file refuses, leaves error() set; the board then stops with an E message. A power cycle ends a
// write in progress, with its byte written (the datasheet: a write under way when a reset comes
// completes while the supply holds).
#ifndef PNEUMARC_SIM_FILE_NV_STORE_H
#define PNEUMARC_SIM_FILE_NV_STORE_H

#include <stddef.h>
#include <stdint.h>

#include "clock.h"
#include "eeprom_file.h"
#include "nv_store.h"

namespace pneumarc_sim {

class FileNvStore final : public pneumarc::NvStore {
 public:
  static constexpr size_t kSize = 4096;       // the ATmega2560's EEPROM
  static constexpr uint32_t kWriteUs = 3400;  // one byte write

  // `path`: the file (nullptr or "": in memory only, erased at start). `clock` times the writes
  // (nullptr: a write is done at once). error() says when the file cannot be used.
  FileNvStore(const char* path, pneumarc::Clock* clock);
  ~FileNvStore() { eeprom_file_close(&file_); }
  FileNvStore(const FileNvStore&) = delete;
  FileNvStore& operator=(const FileNvStore&) = delete;

  size_t size() const override { return file_.size; }
  uint8_t read(uint16_t addr) override;
  bool ready() override;
  void write(uint16_t addr, uint8_t value) override;
  // The board's power cycle: no write in progress any more.
  void powerCycle() { busy_ = false; }

  // Why the store cannot go on (the file, or a write before ready()); nullptr while all is well.
  const char* error() const { return file_.error[0] != '\0' ? file_.error : nullptr; }
  const char* path() const { return file_.path; }
  uint64_t writes() const { return writes_; }

 private:
  eeprom_file file_;
  pneumarc::Clock* clock_;
  bool busy_ = false;
  uint32_t write_started_us_ = 0;
  uint64_t writes_ = 0;
};

}  // namespace pneumarc_sim

#endif
