#!/usr/bin/env bash
# Fuzz run of the firmware's frame decoder and command dispatcher, natively, with
# AddressSanitizer and UndefinedBehaviorSanitizer (tools/fuzz_firmware/fuzz_firmware.cpp).
#
#   bash tools/fuzz_firmware.sh [INPUTS [SEED]]    # default 1000000 inputs, seed 1
#
# Builds build/fuzz_firmware/fuzz_firmware with g++ from the firmware core's sources (again
# only when one of them changed), runs it, prints its count, rejects by kind and wall time,
# then `1 passed, 0 failed` or `0 passed, 1 failed`. The test command runs 20000 inputs.
set -uo pipefail
cd "$(dirname "$0")/.." || exit 1

INPUTS=${1:-1000000}
SEED=${2:-1}
OUT=build/fuzz_firmware
BIN=$OUT/fuzz_firmware
CORE=firmware/lib/pneumarc_core/src
mkdir -p "$OUT"

result() {
  if [ "$1" = 0 ]; then echo "1 passed, 0 failed"; else echo "0 passed, 1 failed"; fi
  exit "$1"
}

sources=("$CORE"/*.cpp tools/fuzz_firmware/fuzz_firmware.cpp)
deps=("${sources[@]}" "$CORE"/*.h firmware/include/*.h tools/fuzz_firmware/*.h tests/firmware/*.h
  tests/firmware/test_firmware/rig.h tools/fuzz_firmware.sh)
stale=0
[ -x "$BIN" ] || stale=1
for f in "${deps[@]}"; do [ "$f" -nt "$BIN" ] && stale=1; done
if [ "$stale" = 1 ]; then
  echo "building $BIN (g++, -fsanitize=address,undefined)"
  if ! g++ -std=gnu++14 -O1 -g -Wall -Wextra -fsanitize=address,undefined -fno-sanitize-recover=all \
    -fno-omit-frame-pointer -I"$CORE" -Ifirmware/include -Itests/firmware -o "$BIN.tmp" "${sources[@]}"; then
    echo "fuzz_firmware: build failed"
    result 1
  fi
  mv "$BIN.tmp" "$BIN"
fi

# halt_on_error: the first finding ends the run with a non-zero exit (UBSan's too, by
# -fno-sanitize-recover). No leak check: the firmware core has no heap, and LeakSanitizer
# cannot run under ptrace (a debugger, some CI sandboxes).
ASAN_OPTIONS=halt_on_error=1:detect_leaks=0 UBSAN_OPTIONS=print_stacktrace=1 "$BIN" "$INPUTS" "$SEED"
result $?
