// The start of every simavr harness under tests/simavr/: read an ELF, make the MCU, load it
// with sleeps that do not pace to wall time and a UART that neither polls nor echoes to stdio.
#ifndef PNEUMARC_TESTS_SIMAVR_HARNESS_LOAD_H_
#define PNEUMARC_TESTS_SIMAVR_HARNESS_LOAD_H_

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

static void harness_no_sleep(avr_t* avr, avr_cycle_count_t how_long) {
  (void)avr;
  (void)how_long;
}

// The loaded MCU, or NULL after a one-line message naming `tool` on stderr.
static avr_t* harness_load(const char* tool, const char* mcu, const char* elf, uint32_t cpu_hz) {
  elf_firmware_t firmware;
  memset(&firmware, 0, sizeof firmware);
  if (elf_read_firmware(elf, &firmware) != 0) {
    fprintf(stderr, "%s: cannot read %s\n", tool, elf);
    return NULL;
  }
  avr_t* avr = avr_make_mcu_by_name(mcu);
  if (avr == NULL) {
    fprintf(stderr, "%s: simavr does not know the MCU '%s'\n", tool, mcu);
    return NULL;
  }
  avr_init(avr);
  avr->log = LOG_ERROR;
  avr->sleep = harness_no_sleep;
  firmware.frequency = cpu_hz;
  avr_load_firmware(avr, &firmware);
  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  return avr;
}

#endif  // PNEUMARC_TESTS_SIMAVR_HARNESS_LOAD_H_
