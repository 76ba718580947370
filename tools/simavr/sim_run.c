/* Runs an AVR ELF under libsimavr and serves the bench protocol of bench_main.cpp.
 *
 *   sim_run MCU FIRMWARE.elf [MAX_CYCLES]
 *
 * The firmware talks through three general-purpose I/O registers, which sit at the same data
 * addresses on the atmega328p and the atmega2560 (datasheets, "Register Summary"):
 *   GPIOR0 (0x3E)  1 = start a measurement, 2 = stop and print the cycles since the start,
 *                  3 = stop and keep the result as the markers' own cost (subtracted later),
 *                  4 = stop and latch the cycles since the start (less the markers' cost) for
 *                  read-back instead of printing them: each read of GPIOR0 then returns the
 *                  next byte of that 32-bit count, LSB first, so that the firmware can keep
 *                  its own statistics over many measurements (tick_bench_main.cpp)
 *   GPIOR1 (0x4A)  console: each byte written goes to stdout
 *   GPIOR2 (0x4B)  exit status: the first write ends the simulation with that status
 * Cycle counts are simavr's avr->cycle, exact and deterministic. Exit status: the firmware's,
 * or 2 when it ran past MAX_CYCLES (default 2e9), 3 when it crashed, 4 on a usage error.
 *
 * Build: cc -O2 -o sim_run sim_run.c -lsimavr   (libsimavr-dev; it brings libelf itself)
 */
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { kGpior0 = 0x3E, kGpior1 = 0x4A, kGpior2 = 0x4B };
enum { kMarkStart = 1, kMarkStop = 2, kMarkCalibrate = 3, kMarkLatch = 4 };

static avr_cycle_count_t g_start;
static avr_cycle_count_t g_overhead;
static uint32_t g_latched;
static unsigned g_latched_byte;
static int g_exit_status = -1;

static void on_marker(avr_t* avr, avr_io_addr_t addr, uint8_t v, void* param) {
  (void)param;
  avr->data[addr] = v;
  if (v == kMarkStart) {
    g_start = avr->cycle;
  } else if (v == kMarkStop) {
    printf("%llu\n", (unsigned long long)(avr->cycle - g_start - g_overhead));
  } else if (v == kMarkCalibrate) {
    g_overhead = avr->cycle - g_start;
  } else if (v == kMarkLatch) {
    const avr_cycle_count_t n = avr->cycle - g_start - g_overhead;
    g_latched = n > UINT32_MAX ? UINT32_MAX : (uint32_t)n;
    g_latched_byte = 0;
  }
}

static uint8_t on_marker_read(avr_t* avr, avr_io_addr_t addr, void* param) {
  (void)avr;
  (void)addr;
  (void)param;
  const uint8_t b = g_latched_byte < 4 ? (uint8_t)(g_latched >> (8 * g_latched_byte)) : 0;
  ++g_latched_byte;
  return b;
}

static void on_console(avr_t* avr, avr_io_addr_t addr, uint8_t v, void* param) {
  (void)param;
  avr->data[addr] = v;
  putchar(v);
}

static void on_exit_status(avr_t* avr, avr_io_addr_t addr, uint8_t v, void* param) {
  (void)param;
  avr->data[addr] = v;
  if (g_exit_status < 0) g_exit_status = v;
  avr->state = cpu_Done;
}

int main(int argc, char** argv) {
  if (argc < 3 || argc > 4) {
    fprintf(stderr, "usage: %s MCU FIRMWARE.elf [MAX_CYCLES]\n", argv[0]);
    return 4;
  }
  const unsigned long long max_cycles = argc == 4 ? strtoull(argv[3], NULL, 0) : 2000000000ULL;
  elf_firmware_t firmware;
  memset(&firmware, 0, sizeof firmware);
  if (elf_read_firmware(argv[2], &firmware) != 0) {
    fprintf(stderr, "sim_run: cannot read %s\n", argv[2]);
    return 4;
  }
  avr_t* avr = avr_make_mcu_by_name(argv[1]);
  if (avr == NULL) {
    fprintf(stderr, "sim_run: simavr does not know the MCU '%s'\n", argv[1]);
    return 4;
  }
  avr_init(avr);
  avr->log = LOG_ERROR;
  firmware.frequency = 16000000;
  avr_load_firmware(avr, &firmware);
  avr_register_io_write(avr, kGpior0, on_marker, NULL);
  avr_register_io_read(avr, kGpior0, on_marker_read, NULL);
  avr_register_io_write(avr, kGpior1, on_console, NULL);
  avr_register_io_write(avr, kGpior2, on_exit_status, NULL);

  int state = cpu_Running;
  while (state != cpu_Done && state != cpu_Crashed && avr->cycle < max_cycles) state = avr_run(avr);
  fflush(stdout);
  if (g_exit_status >= 0) return g_exit_status;
  if (state == cpu_Crashed) {
    fprintf(stderr, "sim_run: the firmware crashed at cycle %llu\n", (unsigned long long)avr->cycle);
    return 3;
  }
  fprintf(stderr, "sim_run: no exit status after %llu cycles (state %d)\n", (unsigned long long)avr->cycle, state);
  return 2;
}
