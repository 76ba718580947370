/* The virtual board's EEPROM kept in a file (sim/PROTOCOL.md, "EEPROM"), shared by the native
 * and the simavr board: the chip's bytes in memory, loaded from the file at start and written
 * back to it byte by byte as they change, so they survive a power cycle, a reflash and a restart
 * of the board. The file is the EEPROM byte for byte (4096 bytes for the ATmega2560 and the
 * native board); a file that does not exist reads as an erased EEPROM (every byte 0xFF) and is
 * created, whole, at the first write. An empty path keeps the bytes in memory only. */
#ifndef PNEUMARC_SIM_EEPROM_FILE_H
#define PNEUMARC_SIM_EEPROM_FILE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum { EEPROM_FILE_MAX_BYTES = 4096, EEPROM_FILE_PATH_MAX = 4096, EEPROM_FILE_ERROR_MAX = EEPROM_FILE_PATH_MAX + 160 };

typedef struct eeprom_file {
  uint8_t bytes[EEPROM_FILE_MAX_BYTES]; /* what the EEPROM holds: bytes[0..size) */
  size_t size;
  char path[EEPROM_FILE_PATH_MAX]; /* "": in memory only */
  int fd;                          /* open for writing once the file exists; -1 before */
  char error[EEPROM_FILE_ERROR_MAX];
} eeprom_file;

/* Loads the EEPROM of `size` bytes (<= EEPROM_FILE_MAX_BYTES) from `path` (NULL or "": memory
 * only, erased). A missing file reads erased; its folder is created now, so that a path that
 * cannot be written fails here rather than at the first write. 0 ok; -1: e->error says why (a
 * file of another size, one that cannot be read or written, a folder that cannot be made). */
int eeprom_file_open(eeprom_file* e, const char* path, size_t size);
/* Puts data[0..len) at addr (addr + len <= size) and writes those bytes through to the file
 * (creating it, whole, the first time). 0 ok; -1: e->error says why (the bytes in memory
 * changed all the same). */
int eeprom_file_store(eeprom_file* e, size_t addr, const uint8_t* data, size_t len);
/* Stores whichever bytes of now[0..size) differ from what it holds (a board whose EEPROM lives
 * elsewhere, as simavr's, calls it after each step). 1 when something changed, 0 when nothing
 * did, -1 on a write error (e->error). */
int eeprom_file_sync(eeprom_file* e, const uint8_t* now);
void eeprom_file_close(eeprom_file* e);

#ifdef __cplusplus
}
#endif

#endif
