/* The native board as a shared library (build/sim/libboard_native.so), for the virtual rig to
 * run in its own process: the protocol of sim/PROTOCOL.md, with the messages in memory instead
 * of on pipes. The board's messages are exactly those the board process would write.
 *
 *   pneumarc_board* b = pneumarc_board_new(path); // its output: the first S (sim_us = 0)
 *   n = pneumarc_board_run(b, in, len, &out);     // in: R/F/P/Q messages; out: U/S/E messages
 *   pneumarc_board_free(b);
 *
 * Each board is independent (several may run in one process, each on one thread at a time). */
#ifndef PNEUMARC_SIM_NATIVE_BOARD_LIBRARY_H
#define PNEUMARC_SIM_NATIVE_BOARD_LIBRARY_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Changes whenever a function below changes; the caller checks it before using the others. */
#define PNEUMARC_BOARD_LIB_ABI 2

typedef struct pneumarc_board pneumarc_board;

int pneumarc_board_abi(void);
/* A powered board whose output holds its first S message; NULL if out of memory. Its EEPROM is
 * the file `eeprom_path` (sim/PROTOCOL.md, "EEPROM"); NULL: board_native.eeprom beside this
 * library (build/sim/board_native.eeprom); "": an erased EEPROM in memory only. A file that
 * cannot be used makes the output an E message instead (and the board runs nothing). */
pneumarc_board* pneumarc_board_new(const char* eeprom_path);
void pneumarc_board_free(pneumarc_board* board);
/* Runs the whole messages in in[0..len) and returns the bytes of the board's messages since
 * the previous call (*out points at them until the next call on this board). A malformed or
 * truncated message, or a message after the board failed or quit, ends in an E message. */
size_t pneumarc_board_run(pneumarc_board* board, const uint8_t* in, size_t len, const uint8_t** out);

#ifdef __cplusplus
}
#endif

#endif
