#!/usr/bin/env bash
# The project's test command:  bash tools/test.sh
#
# Runs tools/setup.sh, then every suite in SUITES below. Each suite prints its own summary;
# the last line is the total, `N passed, N failed` (a googletest case, a pytest test, a build
# and a lint run each count as one test). Exits non-zero if anything failed. A benchmark's line
# in the summary says `benchmark, not counted`: its figures are printed, never counted as a
# passed test, but a benchmark that crashes or does not build counts as one failure.
#
#   bash tools/test.sh --quick   the everyday loop (under 3 minutes): setup (a few seconds when
#                                all is there), then QUICK_SUITES: generated files, googletest
#                                without sanitizers, clang-format, ruff, ruff format, mypy, and
#                                the pytest tests not marked slow, avr or rig (markers in
#                                pyproject.toml). CI runs all.
#
#   PNEUMARC_PIO_ONLINE=1     use the stock PlatformIO envs (native, uno, megaatmega2560) and
#                             the registry, instead of the offline_* twins
#   PNEUMARC_LINT_STRICT=0    report clang-format, ruff and mypy findings without counting them as
#                             failures (the default, 1, counts them: style is part of the tests)
set -uo pipefail
cd "$(dirname "$0")/.." || exit 1

QUICK=0
case "${1:-}" in
  --quick) QUICK=1 ;;
  "") ;;
  *)
    echo "usage: bash tools/test.sh [--quick]" >&2
    exit 2
    ;;
esac
# The quick tier's pytest selection (markers registered in pyproject.toml).
QUICK_MARKERS="not slow and not avr and not rig"

LOG_DIR=.pio/test-logs
mkdir -p "$LOG_DIR"
now() { echo "${EPOCHREALTIME/./}"; }  # microseconds
secs() { local us=$(($(now) - $1)); printf '%d.%d s' $((us / 1000000)) $((us / 100000 % 10)); }

if ! bash tools/setup.sh; then
  echo "setup failed"
  echo "0 passed, 1 failed"
  exit 1
fi
if [ -x .venv/bin/python ]; then export PATH="$PWD/.venv/bin:$PATH"; fi

if [ "${PNEUMARC_PIO_ONLINE:-0}" = 1 ]; then
  PIO=(python3 -m platformio) ENV_PREFIX=""
else
  PIO=(python3 tools/pio_offline.py) ENV_PREFIX="offline_"
fi

TOTAL_PASSED=0 TOTAL_FAILED=0 TOTAL_SKIPPED=0
SUMMARY=()
# record SUITE PASSED FAILED [NOTE]: one suite's result, counted into the totals.
record() {
  TOTAL_PASSED=$((TOTAL_PASSED + $2)) TOTAL_FAILED=$((TOTAL_FAILED + $3))
  local line
  line=$(printf '%-21s %3d passed, %d failed  %s' "$1" "$2" "$3" "${4:-}")
  SUMMARY+=("$line")
  echo "--> $line"
}
# lint_result SUITE OK DETAIL: a lint counts when clean, and when dirty only in strict mode.
lint_result() {
  if [ "$2" = 1 ]; then
    record "$1" 1 0 "$3"
  elif [ "${PNEUMARC_LINT_STRICT:-1}" = 1 ]; then
    record "$1" 0 1 "$3"
  else
    note "$1" "report only: $3 (not counted: PNEUMARC_LINT_STRICT=0)"
  fi
}
# note SUITE TEXT: a summary line that counts nothing (a suite with nothing to run yet).
note() {
  SUMMARY+=("$(printf '%-21s %s' "$1" "$2")")
  echo "--> ${SUMMARY[-1]}"
}
# bench SUITE LOG CMD...: runs a benchmark, which prints figures and asserts none. It ran: a
# summary line `benchmark, not counted` (no pass). It crashed or did not build: one failure.
bench() {
  local name=$1 log=$LOG_DIR/$2 t
  shift 2
  t=$(now)
  "$@" 2>&1 | tee "$log"
  local rc=${PIPESTATUS[0]}
  if [ "$rc" -eq 0 ]; then
    note "$name" "benchmark, not counted: $* (figures in $log), $(secs "$t")"
  else
    record "$name" 0 1 "benchmark $* did not run to its end (exit $rc, log: $log), $(secs "$t")"
  fi
}

# ---- suites: each one calls `record` once per result line it wants in the summary ----------

suite_native() {  # googletest programs in tests/firmware/test_*, on the host
  native_tests native
}

suite_native_asan() {  # the same programs built with AddressSanitizer and UndefinedBehaviorSanitizer
  native_tests native_asan
}

# native_tests ENV: `pio test` of one native env, counted from its JSON report.
native_tests() {
  local name=${1/_/ } env=${ENV_PREFIX}$1 report=$LOG_DIR/$1.json t
  t=$(now)
  rm -f "$report"
  "${PIO[@]}" test -e "$env" --json-output-path "$report"
  local rc=$?
  if [ ! -s "$report" ]; then
    record "$name" 0 1 "pio test -e $env wrote no report (exit $rc), $(secs "$t")"
    return
  fi
  local counts
  counts=$(python3 -c 'import json, sys
r = json.load(open(sys.argv[1]))
bad = r["failure_nums"] + r["error_nums"]
print(r["testcase_nums"] - bad - r["skipped_nums"], bad, r["skipped_nums"])' "$report")
  read -r passed failed skipped <<<"$counts"
  if [ "$rc" -ne 0 ] && [ "$failed" -eq 0 ]; then failed=1; fi  # pio failed outside any test case
  TOTAL_SKIPPED=$((TOTAL_SKIPPED + skipped))
  record "$name" "$passed" "$failed" "pio test -e $env, $skipped skipped, $(secs "$t")"
}

suite_avr() {  # firmware builds; the flash/RAM lines are PlatformIO's checkprogsize output
  local board env log t
  for board in megaatmega2560 uno; do
    env=${ENV_PREFIX}$board log=$LOG_DIR/build_$board.log t=$(now)
    if "${PIO[@]}" run -e "$env" 2>&1 | tee "$log"; then
      record "build $board" 1 0 "$(grep -E '^(Flash|RAM):' "$log" | sed 's/ \[.*\] */ /' | tr -s ' ' | paste -sd';' | sed 's/;/; /'), $(secs "$t")"
    else
      record "build $board" 0 1 "pio run -e $env failed, $(secs "$t")"
    fi
  done
}

suite_clang_format() {  # Google style, 120 columns (.clang-format); generated files skipped
  local out
  if out=$(bash tools/clang_format_check.sh); then
    lint_result clang-format 1 "all files formatted"
  else
    echo "$out"
    lint_result clang-format 0 "$(grep -c 'needs clang-format' <<<"$out") file(s) not formatted"
  fi
}

# The Python trees that ruff checks and formats (ruff.toml).
python_dirs() {
  local d
  for d in tools host tests platforms; do [ -d "$d" ] && echo "$d"; done
}

suite_ruff() {  # lint: pycodestyle, pyflakes, bugbear, import order, pyupgrade (ruff.toml)
  local dirs
  mapfile -t dirs < <(python_dirs)
  if python3 -m ruff check "${dirs[@]}"; then
    lint_result ruff 1 "${dirs[*]} clean"
  else
    lint_result ruff 0 "findings in ${dirs[*]}"
  fi
}

suite_ruff_format() {  # the Python trees are as ruff format writes them
  local dirs
  mapfile -t dirs < <(python_dirs)
  if python3 -m ruff format --check "${dirs[@]}"; then
    lint_result "ruff format" 1 "${dirs[*]} formatted"
  else
    lint_result "ruff format" 0 "run: python3 -m ruff format ${dirs[*]}"
  fi
}

suite_mypy() {  # the pneumarc package type-checks ([tool.mypy] in pyproject.toml)
  local log=$LOG_DIR/mypy.log t
  t=$(now)
  python3 -m mypy 2>&1 | tee "$log"
  if [ "${PIPESTATUS[0]}" -eq 0 ]; then
    lint_result mypy 1 "$(tail -n 1 "$log"), $(secs "$t")"
  else
    lint_result mypy 0 "$(tail -n 1 "$log"), $(secs "$t")"
  fi
}

suite_sim_devices() {  # the virtual rig's C device models (googletest), and its board builds
  local log=$LOG_DIR/sim_devices.log t passed failed
  t=$(now)
  if ! make -s -C sim native "$PWD/build/sim/test_devices" >"$log" 2>&1; then
    tail -n 20 "$log"
    record "sim devices" 0 1 "make -C sim failed (log: $log), $(secs "$t")"
    return
  fi
  build/sim/test_devices 2>&1 | tee -a "$log"
  passed=$(grep -oE '^\[  PASSED  \] [0-9]+' "$log" | grep -oE '[0-9]+$' || echo 0)
  failed=$(grep -oE '^\[  FAILED  \] [0-9]+ test' "$log" | grep -oE '[0-9]+' || echo 0)
  record "sim devices" "${passed:-0}" "${failed:-0}" "build/sim/test_devices, $(secs "$t")"
}

suite_pytest() {  # host-side tests in tests/host, virtual-rig tests in tests/sim (--quick: QUICK_MARKERS)
  local log=$LOG_DIR/pytest.log t rc dirs=() select=()
  t=$(now)
  for d in tests/host tests/sim; do [ -d "$d" ] && dirs+=("$d"); done
  ((${#dirs[@]})) || { note pytest "no tests/host or tests/sim"; return; }
  if [ "$QUICK" = 1 ]; then log=$LOG_DIR/pytest_quick.log select=(-m "$QUICK_MARKERS"); fi
  python3 -m pytest -q --durations=15 "${select[@]}" "${dirs[@]}" 2>&1 | tee "$log"
  rc=${PIPESTATUS[0]}
  if [ "$rc" -eq 5 ]; then  # pytest: no tests collected
    note pytest "no tests collected in tests/host"
    return
  fi
  local last passed failed
  last=$(grep -E '[0-9]+ (passed|failed|errors?)' "$log" | tail -n 1)  # "3 passed, 1 failed in 0.2s"
  count() { grep -oE "[0-9]+ $1" <<<"$last" | grep -oE '^[0-9]+' || echo 0; }
  passed=$(count passed)
  failed=$(($(count failed) + $(count 'errors?')))
  if [ "$rc" -ne 0 ] && [ "$failed" -eq 0 ]; then failed=1; fi
  local deselected
  deselected=$(count deselected)
  if ((deselected)); then
    record pytest "$passed" "$failed" "-m \"$QUICK_MARKERS\": $deselected deselected, $(secs "$t")"
  else
    record pytest "$passed" "$failed" "$(secs "$t")"
  fi
}

suite_default_header() {  # firmware/include/readout_weights.h is what host train makes from shared/fixtures/
  counted "default header" default_header.log bash tests/checks/default_header.sh
}

suite_generated() {  # generated files must be what their generators make from shared/ today
  local gen ok=0 bad=0
  for gen in "python3 tools/gen_wire.py --check" "python3 tools/make_golden.py --check" \
    "python3 tools/gen_sine_table.py --check firmware/lib/pneumarc_core/src/sine_table.h" \
    "python3 tools/sim_testweights.py --check" "python3 tools/make_readout_golden.py --check"; do
    if $gen; then ok=$((ok + 1)); else bad=$((bad + 1)); fi
  done
  record generated "$ok" "$bad" "wire codec and docs, golden vectors, sine table, test weights, readout vectors"
}

# counted SUITE LOG CMD...: runs a script that ends with `N passed, N failed` and records it.
counted() {
  local name=$1 log=$LOG_DIR/$2 t line passed failed
  shift 2
  t=$(now)
  "$@" 2>&1 | tee "$log"
  local rc=${PIPESTATUS[0]}
  line=$(grep -E '^[0-9]+ passed, [0-9]+ failed' "$log" | tail -n 1)
  if [ -z "$line" ]; then
    record "$name" 0 1 "$* printed no summary (exit $rc), $(secs "$t")"
    return
  fi
  read -r passed _ failed _ <<<"$line"
  if [ "$rc" -ne 0 ] && [ "$failed" -eq 0 ]; then failed=1; fi
  record "$name" "$passed" "$failed" "$*, $(secs "$t")"
}

suite_fuzz_firmware() {  # a fixed slice of the firmware link fuzz run (tools/fuzz_firmware.sh), sanitizers on
  counted "fuzz firmware" fuzz_firmware.log bash tools/fuzz_firmware.sh 20000
}

suite_simavr() {  # the readout on both AVRs under simavr gives a Python reference's values bit for bit
  counted simavr simavr.log bash tests/simavr/readout_exact.sh
}

suite_simavr_bench() {  # cycles of the readout and of one firmware tick on both AVRs (a benchmark; before pytest,
  # whose test_train_cli compares build/simavr/bench_atmega2560.log with the published figures)
  bench "simavr bench" simavr_bench.log bash tools/simavr/bench.sh
}

suite_simavr_reset() {  # the real Uno and Mega images under simavr: every DAC at 0 within 5 ms of reset
  counted "simavr reset" simavr_reset.log bash tests/simavr/reset_to_zero.sh
}

suite_weights_guard() {  # a weights header of another format version must not build
  counted "weights guard" weights_guard.log bash tests/checks/weights_guard.sh
}

suite_simavr_waveform() {  # the waveform generator on both AVRs gives the PC's values bit for bit
  local log=$LOG_DIR/simavr_waveform.log t
  t=$(now)
  if bash tests/simavr/waveform_crosscheck.sh >"$log" 2>&1; then
    record "simavr waveform" 1 0 "AVR == PC on every case, $(secs "$t")"
  else
    tail -n 20 "$log"
    record "simavr waveform" 0 1 "tests/simavr/waveform_crosscheck.sh failed (log: $log), $(secs "$t")"
  fi
}

suite_simavr_stack() {  # the real Uno and Mega images under simavr: >= 128 bytes of stack left, weights < 64 KB
  counted "simavr stack" simavr_stack.log bash tests/simavr/stack_check.sh
}

suite_twin_diversity() {  # prints r_bar and PC1 of 200 s trials on the twin beside the paper's (a benchmark)
  bench "twin diversity" twin_diversity.log python3 -u tools/check_twin_diversity.py
}

suite_sim_bench() {  # prints the virtual rig's speed on both backends (a benchmark)
  bench "sim bench" sim_bench.log python3 -m pneumarc.cli sim --bench 10
}

SUITES=(generated default_header native native_asan fuzz_firmware avr weights_guard simavr simavr_bench simavr_waveform simavr_stack simavr_reset sim_devices clang_format ruff ruff_format mypy pytest twin_diversity sim_bench)
# The everyday loop (--quick): no sanitizers, no firmware or simavr builds, no virtual rig.
QUICK_SUITES=(generated native clang_format ruff ruff_format mypy pytest)
if [ "$QUICK" = 1 ]; then SUITES=("${QUICK_SUITES[@]}"); fi

# ---- run ----------------------------------------------------------------------------------
# Each suite's wall time, printed before the summary: where the test command's minutes go.
TIMES=()
started_all=$(now)
for suite in "${SUITES[@]}"; do
  echo
  echo "==> suite: $suite"
  start=$(now)
  "suite_$suite"
  us=$(($(now) - start))
  TIMES+=("$(printf '%-16s %7s' "$suite" "$(secs "$start")")")
  # PlatformIO's suites take seconds offline; far longer means it went looking for the registry.
  case $suite in native | native_asan | avr | weights_guard | simavr | simavr_waveform | simavr_stack | simavr_bench)
    if ((us > 45000000)); then echo "!! suite $suite took $(secs "$start"): did PlatformIO try the registry?"; fi ;;
  esac
done

echo
echo "==> wall time per suite"
printf '  %s\n' "${TIMES[@]}"
printf '  %-16s %7s\n' "all (no setup)" "$(secs "$started_all")"

echo
echo "==> summary"
printf '  %s\n' "${SUMMARY[@]}"
if ((TOTAL_SKIPPED)); then
  echo "$TOTAL_PASSED passed, $TOTAL_FAILED failed, $TOTAL_SKIPPED skipped"
else
  echo "$TOTAL_PASSED passed, $TOTAL_FAILED failed"
fi
((TOTAL_FAILED == 0))
