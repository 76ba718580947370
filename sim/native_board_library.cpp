// The native board as a library in the rig's process (native_board_library.h): native_board.h's
// Board with its messages parsed from and written to memory.
#include "native_board_library.h"

#include <dlfcn.h>
#include <stdio.h>
#include <string.h>

#include <new>
#include <string>
#include <vector>

#include "board_protocol.h"
#include "native_board.h"

namespace {

class MemoryOutput : public pneumarc_sim::BoardOutput {
 public:
  void message(uint8_t tag, const void* payload, uint16_t len) override {
    const uint8_t head[3] = {tag, static_cast<uint8_t>(len & 0xFF), static_cast<uint8_t>(len >> 8)};
    bytes.insert(bytes.end(), head, head + sizeof head);
    const uint8_t* p = static_cast<const uint8_t*>(payload);
    bytes.insert(bytes.end(), p, p + len);
  }
  void fatal(const char* text) override {
    const size_t n = strlen(text);
    message(BP_FATAL, text, static_cast<uint16_t>(n < size_t{BP_MAX_PAYLOAD} ? n : size_t{BP_MAX_PAYLOAD}));
  }

  std::vector<uint8_t> bytes;
  std::vector<uint8_t> handed;  // what the last run() returned, kept until the next one
};

}  // namespace

struct pneumarc_board {
  explicit pneumarc_board(const char* eepromPath) : board(&output, eepromPath) {}
  MemoryOutput output;
  pneumarc_sim::Board board;
  bool done = false;  // quit or failed: nothing more runs
  bp_message msg;
};

namespace {

// board_native.eeprom in the folder of the file this library was loaded from.
std::string defaultEepromPath() {
  Dl_info info;
  const char* self = dladdr(reinterpret_cast<void*>(&pneumarc_board_abi), &info) != 0 ? info.dli_fname : nullptr;
  const char* slash = self != nullptr ? strrchr(self, '/') : nullptr;
  if (slash == nullptr) return "board_native.eeprom";
  return std::string(self, static_cast<size_t>(slash - self) + 1) + "board_native.eeprom";
}

void runMessages(pneumarc_board* b, const uint8_t* in, size_t len) {
  size_t pos = 0;
  if (len > 0 && b->done) b->output.fatal("a message after the board quit or failed");
  while (pos < len && !b->done) {
    if (len - pos < 3) {
      b->output.fatal("truncated message (fewer than 3 header bytes)");
      b->done = true;
      break;
    }
    const uint16_t n = static_cast<uint16_t>(in[pos + 1] | (in[pos + 2] << 8));
    if (n > BP_MAX_PAYLOAD || len - pos - 3 < n) {
      b->output.fatal(n > BP_MAX_PAYLOAD ? "malformed message (length over 1024)" : "truncated message payload");
      b->done = true;
      break;
    }
    b->msg.tag = in[pos];
    b->msg.len = n;
    memcpy(b->msg.payload, in + pos + 3, n);
    pos += 3 + size_t{n};
    if (!b->board.handle(b->msg)) b->done = true;  // the rest of `in` is not run, as the process exits
  }
}

}  // namespace

extern "C" {

int pneumarc_board_abi(void) { return PNEUMARC_BOARD_LIB_ABI; }

pneumarc_board* pneumarc_board_new(const char* eeprom_path) {
  pneumarc_board* b = nullptr;
  try {
    const std::string path = eeprom_path != nullptr ? std::string(eeprom_path) : defaultEepromPath();
    b = new pneumarc_board(path.c_str());
    b->output.bytes.reserve(4096);
  } catch (const std::bad_alloc&) {
    delete b;
    return nullptr;
  }
  b->done = b->board.failed();  // an EEPROM file or a device model that cannot be used: its E is the output
  if (!b->done) b->board.start();
  return b;
}

void pneumarc_board_free(pneumarc_board* board) { delete board; }

size_t pneumarc_board_run(pneumarc_board* b, const uint8_t* in, size_t len, const uint8_t** out) {
  try {
    runMessages(b, in, len);
  } catch (const std::bad_alloc&) {  // the output buffer could not grow: say so, run nothing more
    b->done = true;
    b->output.bytes.clear();
    b->output.bytes.shrink_to_fit();
    static const uint8_t kOutOfMemory[] = {BP_FATAL, 13,  0,   'o', 'u', 't', ' ', 'o',
                                           'f',      ' ', 'm', 'e', 'm', 'o', 'r', 'y'};
    *out = kOutOfMemory;
    return sizeof kOutOfMemory;
  }
  b->output.handed.swap(b->output.bytes);
  b->output.bytes.clear();
  *out = b->output.handed.data();
  return b->output.handed.size();
}

}  // extern "C"
