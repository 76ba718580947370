#!/usr/bin/env bash
# Shows that a weights header of another format version refuses to build, and that the
# checked-in one builds: compiles readout.cpp against the real header, then against copies
# whose PNEUMARC_WEIGHTS_FORMAT is 1 (the format before) and missing. Prints `N passed, N failed`.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1
SRC=firmware/lib/pneumarc_core/src
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
passed=0 failed=0
compile() { g++ -std=gnu++14 -fsyntax-only -I"$1" -I"$SRC" "$SRC/readout.cpp" 2>&1; }
check() {  # NAME EXPECT(ok|refused) INCLUDE_DIR
  local out rc
  out=$(compile "$3")
  rc=$?
  if { [ "$2" = ok ] && [ $rc -eq 0 ]; } ||
    { [ "$2" = refused ] && [ $rc -ne 0 ] && grep -q 'not weights format v2' <<<"$out"; }; then
    echo "ok    $1"
    passed=$((passed + 1))
  else
    echo "FAIL  $1 (expected $2, compiler exit $rc)"
    echo "$out" | head -n 5
    failed=$((failed + 1))
  fi
}
check "checked-in header builds" ok firmware/include
mkdir -p "$tmp/v1" "$tmp/none"
sed 's/^#define PNEUMARC_WEIGHTS_FORMAT 2$/#define PNEUMARC_WEIGHTS_FORMAT 1/' firmware/include/readout_weights.h >"$tmp/v1/readout_weights.h"
grep -v '^#define PNEUMARC_WEIGHTS_FORMAT' firmware/include/readout_weights.h >"$tmp/none/readout_weights.h"
if cmp -s firmware/include/readout_weights.h "$tmp/v1/readout_weights.h"; then
  echo "FAIL  could not make a format-1 copy: no '#define PNEUMARC_WEIGHTS_FORMAT 2' line"
  failed=$((failed + 1))
fi
check "format 1 header refused" refused "$tmp/v1"
check "header without a format refused" refused "$tmp/none"
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ]
