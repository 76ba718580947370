#!/usr/bin/env bash
# Stack high-water mark of the real Uno and Mega firmware (the Arduino sketch with Wire and
# Serial) under simavr, and where the readout weights landed in flash.
#
#   bash tests/simavr/stack_check.sh         # prints `uno stack: N bytes free of M at minimum`,
#                                            # the same for the Mega, then `N passed, N failed`
#
# Builds both images with PlatformIO (the offline_* envs through tools/pio_offline.py, or the
# stock envs with PNEUMARC_PIO_ONLINE=1) into build/simavr_images (tests/simavr/build_images.sh), so that it never touches
# anyone's .pio/build, and the simavr harness stack_run.c. stack_check.py then runs each image
# for 5 simulated seconds with a host on the UART (a start_waveform among other commands) and
# the virtual rig's ADS1115/MCP4725 models (sim/devices) on I2C, and again with nothing on the bus; see its docstring. Fails
# if either board keeps fewer than 128 bytes free (STACK_MIN_FREE overrides). About 10 s.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1

OUT=build/stack_check
mkdir -p "$OUT"

fail() {
  echo "stack_check: $*" >&2
  echo "0 passed, 1 failed"
  exit 1
}

source tests/simavr/build_images.sh
build_images || fail "the firmware did not build (log: $IMAGES/pio.log)"
awk '/^Processing /{env = $2} /^(RAM|Flash):/{print env ": " $0}' "$IMAGES/pio.log"

cc -O2 -Wall -Wextra -Werror -Isim/devices -o "$OUT/stack_run" tests/simavr/stack_run.c sim/devices/*.c -lsimavr ||
  fail "cannot build stack_run (libsimavr-dev)"

python3 tests/simavr/stack_check.py --harness "$OUT/stack_run" --min-free "${STACK_MIN_FREE:-128}" \
  uno="$IMAGES/$UNO/firmware.elf" mega="$IMAGES/$MEGA/firmware.elf"
