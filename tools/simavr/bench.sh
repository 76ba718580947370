#!/usr/bin/env bash
# Readout on AVR under simavr: cycle table for the atmega2560 and the atmega328p at 16 MHz,
# built with Debian's avr-gcc -Os (no Arduino core); then the cost of one whole firmware tick
# (tick_bench.sh). A benchmark: it prints figures and judges none of them.
#
#   bash tools/simavr/bench.sh            # the readout's table, then the tick's
#
# Builds tools/simavr/sim_run (libsimavr harness), the vectors (gen_bench_vectors.py ->
# build/simavr/bench_vectors.h) and bench_main.cpp with the core's readout for each board, and
# runs it (log: build/simavr/bench_<board>.log). The exit status is non-zero if a program did
# not build or did not run to its end (then its figures mean nothing). The same program's
# bit-exactness verdict is a test: tests/simavr/readout_exact.sh. Takes a few seconds.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1

OUT=build/simavr
CORE=firmware/lib/pneumarc_core/src
BOARDS=(atmega2560 atmega328p)
TICK_CYCLES=160000  # 10 ms at 16 MHz
mkdir -p "$OUT"

fail() {
  echo "bench: $*" >&2
  exit 1
}

cc -O2 -Wall -Wextra -Werror -o "$OUT/sim_run" tools/simavr/sim_run.c -lsimavr || fail "cannot build sim_run (libsimavr-dev)"
python3 tools/simavr/gen_bench_vectors.py >"$OUT/bench_vectors.h.tmp" || fail "cannot generate the vectors"
mv "$OUT/bench_vectors.h.tmp" "$OUT/bench_vectors.h"

BROKEN=0
for mcu in "${BOARDS[@]}"; do
  elf="$OUT/bench_$mcu.elf"
  if ! avr-g++ -mmcu="$mcu" -DF_CPU=16000000UL -std=gnu++14 -Os -Wall -Wextra -Werror \
    -ffunction-sections -fdata-sections -Wl,--gc-sections \
    -I"$CORE" -Ifirmware/include -I"$OUT" \
    tools/simavr/bench_main.cpp "$CORE/readout.cpp" "$CORE/status.cpp" "$CORE/readout_avr.S" -o "$elf"; then
    echo "bench: $mcu: build failed" >&2
    BROKEN=$((BROKEN + 1))
    continue
  fi
  # The program's verdict lines are tests/simavr/readout_exact.sh's; here only that it ran.
  if ! "$OUT/sim_run" "$mcu" "$elf" >"$OUT/bench_$mcu.log" 2>&1; then
    echo "bench: $mcu: the bench did not run to its end (log: $OUT/bench_$mcu.log)" >&2
    BROKEN=$((BROKEN + 1))
  fi
done

echo
printf '%-11s %-13s %-11s %8s %9s %9s\n' board case what cycles "us@16MHz" "% of tick"
for mcu in "${BOARDS[@]}"; do
  [ -f "$OUT/bench_$mcu.log" ] || continue
  awk -v mcu="$mcu" -v tick="$TICK_CYCLES" '$1 == "cycles" {
    printf "%-11s %-13s %-11s %8d %9.1f %8.2f%%\n", mcu, $2, $3, $4, $4 / 16.0, 100.0 * $4 / tick }' \
    "$OUT/bench_$mcu.log"
done
echo "(estimate = the whole readout: kernel + bias, rounding, shift (16 unless the case says), saturation;"
echo " push = clamp, centre and store one tick; kernel = the AVR multiply-accumulate alone;"
echo " portable_c = the same sum as a plain int64 C loop, for comparison)"
echo

# One firmware tick (its own table); it exits non-zero when the firmware did not really tick.
bash tools/simavr/tick_bench.sh || BROKEN=$((BROKEN + 1))
if [ "$BROKEN" -ne 0 ]; then
  echo "bench: $BROKEN program(s) did not build or run; their figures are missing or not to be trusted" >&2
  exit 1
fi
