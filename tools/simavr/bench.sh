#!/usr/bin/env bash
# Readout on AVR under simavr: cycle table and bit-exactness check, for the atmega2560 and
# the atmega328p at 16 MHz, built with Debian's avr-gcc -Os (no Arduino core); then the cost
# of one whole firmware tick (tick_bench.sh).
#
#   bash tools/simavr/bench.sh            # tables + per-board results, then the total
#
# Builds tools/simavr/sim_run (libsimavr harness), generates the expected values with the
# Python reference (gen_bench_vectors.py -> build/simavr/bench_vectors.h), builds
# bench_main.cpp with the core's readout for each board and runs it. The last line is
# `N passed, N failed` over both boards, the tick bench's runs included; the exit status is
# non-zero if anything failed or did not build. Takes a few seconds.
set -uo pipefail
cd "$(dirname "$0")/../.."

OUT=build/simavr
CORE=firmware/lib/pneumarc_core/src
BOARDS=(atmega2560 atmega328p)
TICK_CYCLES=160000  # 10 ms at 16 MHz
mkdir -p "$OUT"

fail() {
  echo "bench: $*" >&2
  echo "0 passed, 1 failed"
  exit 1
}

cc -O2 -Wall -Wextra -Werror -o "$OUT/sim_run" tools/simavr/sim_run.c -lsimavr || fail "cannot build sim_run (libsimavr-dev)"
python3 tools/simavr/gen_bench_vectors.py >"$OUT/bench_vectors.h.tmp" || fail "cannot generate the expected values"
mv "$OUT/bench_vectors.h.tmp" "$OUT/bench_vectors.h"

PASSED=0 FAILED=0
for mcu in "${BOARDS[@]}"; do
  elf="$OUT/bench_$mcu.elf"
  if ! avr-g++ -mmcu="$mcu" -DF_CPU=16000000UL -std=gnu++14 -Os -Wall -Wextra -Werror \
    -ffunction-sections -fdata-sections -Wl,--gc-sections \
    -I"$CORE" -Ifirmware/include -I"$OUT" \
    tools/simavr/bench_main.cpp "$CORE/readout.cpp" "$CORE/status.cpp" "$CORE/readout_avr.S" -o "$elf"; then
    echo "bench: $mcu: build failed" >&2
    FAILED=$((FAILED + 1))
    continue
  fi
  "$OUT/sim_run" "$mcu" "$elf" >"$OUT/bench_$mcu.log" 2>&1
  rc=$?
  grep -v '^cycles \|^Loaded ' "$OUT/bench_$mcu.log" | sed "s/^/$mcu: /"
  line=$(grep -E '^[0-9]+ passed, [0-9]+ failed$' "$OUT/bench_$mcu.log" | tail -1)
  if [ -z "$line" ]; then
    echo "bench: $mcu: no result line (sim_run exit $rc)" >&2
    FAILED=$((FAILED + 1))
    continue
  fi
  read -r p _ f _ <<<"$line"
  PASSED=$((PASSED + p)) FAILED=$((FAILED + f))
  if [ "$rc" -ne 0 ] && [ "$f" -eq 0 ]; then FAILED=$((FAILED + 1)); fi  # non-zero exit, nothing reported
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

# One firmware tick (its own table); its last line is its own `N passed, N failed`.
tick_out=$(bash tools/simavr/tick_bench.sh 2>&1)
tick_rc=$?
printf '%s\n' "$tick_out" | grep -vE '^[0-9]+ passed, [0-9]+ failed$'
line=$(printf '%s\n' "$tick_out" | grep -E '^[0-9]+ passed, [0-9]+ failed$' | tail -1)
if [ -z "$line" ]; then
  echo "bench: the tick bench printed no result line (exit $tick_rc)" >&2
  FAILED=$((FAILED + 1))
else
  read -r p _ f _ <<<"$line"
  PASSED=$((PASSED + p)) FAILED=$((FAILED + f))
  if [ "$tick_rc" -ne 0 ] && [ "$f" -eq 0 ]; then FAILED=$((FAILED + 1)); fi
fi
echo "$PASSED passed, $FAILED failed"
[ "$FAILED" -eq 0 ]
