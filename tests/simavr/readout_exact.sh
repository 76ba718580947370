#!/usr/bin/env bash
# The readout on AVR under simavr gives the Python reference's values bit for bit, on the
# atmega2560 and the atmega328p at 16 MHz, built with Debian's avr-gcc -Os (no Arduino core).
#
#   bash tests/simavr/readout_exact.sh     # per-board results, then `N passed, N failed`
#
# Builds tools/simavr/sim_run.c (the libsimavr harness), generates the expected values with the
# Python reference (tools/simavr/gen_bench_vectors.py from readout_ref.py -> bench_vectors.h),
# builds tools/simavr/bench_main.cpp (the checks and the cycle figures in one program, see its
# comment) with the core's readout for each board and runs it. The last line is `N passed,
# N failed` over both boards; the exit status is non-zero if anything failed or did not build.
# The cycle figures are left to tools/simavr/bench.sh. Takes a few seconds.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1

OUT=build/readout_exact
CORE=firmware/lib/pneumarc_core/src
BOARDS=(atmega2560 atmega328p)
mkdir -p "$OUT"

fail() {
  echo "readout_exact: $*" >&2
  echo "0 passed, 1 failed"
  exit 1
}

cc -O2 -Wall -Wextra -Werror -o "$OUT/sim_run" tools/simavr/sim_run.c -lsimavr || fail "cannot build sim_run (libsimavr-dev)"
python3 tools/simavr/gen_bench_vectors.py >"$OUT/bench_vectors.h.tmp" || fail "cannot generate the expected values"
mv "$OUT/bench_vectors.h.tmp" "$OUT/bench_vectors.h"

PASSED=0 FAILED=0
for mcu in "${BOARDS[@]}"; do
  elf="$OUT/readout_exact_$mcu.elf" log="$OUT/readout_exact_$mcu.log"
  if ! avr-g++ -mmcu="$mcu" -DF_CPU=16000000UL -std=gnu++14 -Os -Wall -Wextra -Werror \
    -ffunction-sections -fdata-sections -Wl,--gc-sections \
    -I"$CORE" -Ifirmware/include -I"$OUT" \
    tools/simavr/bench_main.cpp "$CORE/readout.cpp" "$CORE/status.cpp" "$CORE/readout_avr.S" -o "$elf"; then
    echo "readout_exact: $mcu: build failed" >&2
    FAILED=$((FAILED + 1))
    continue
  fi
  "$OUT/sim_run" "$mcu" "$elf" >"$log" 2>&1
  rc=$?
  grep -v '^cycles \|^Loaded ' "$log" | sed "s/^/$mcu: /"
  line=$(grep -E '^[0-9]+ passed, [0-9]+ failed$' "$log" | tail -1)
  if [ -z "$line" ]; then
    echo "readout_exact: $mcu: no result line (sim_run exit $rc)" >&2
    FAILED=$((FAILED + 1))
    continue
  fi
  read -r p _ f _ <<<"$line"
  PASSED=$((PASSED + p)) FAILED=$((FAILED + f))
  if [ "$rc" -ne 0 ] && [ "$f" -eq 0 ]; then FAILED=$((FAILED + 1)); fi  # non-zero exit, nothing reported
done
echo "$PASSED passed, $FAILED failed"
[ "$FAILED" -eq 0 ]
