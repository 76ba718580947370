#!/usr/bin/env bash
# Checks C/C++ files against .clang-format (Google style, 120 columns) without changing them.
#
#   bash tools/clang_format_check.sh            every C/C++ file of firmware/, sim/, their tests,
#                                               tools/simavr/ and tools/fuzz_firmware/
#   bash tools/clang_format_check.sh FILE...    these files (what .pre-commit-config.yaml passes)
#
# Generated files (GENERATED in their first 3 lines) are skipped: they are checked against their
# generator instead. Prints "needs clang-format -i: FILE" per file that differs; exit status 1 if
# any does, 0 if none.
set -uo pipefail
cd "$(dirname "$0")/.." || exit 2

DIRS=(firmware tests/firmware sim tests/sim tests/simavr tools/simavr tools/fuzz_firmware)

files() {
  if (($#)); then
    printf '%s\n' "$@"
  else
    local dirs=() d
    for d in "${DIRS[@]}"; do [ -d "$d" ] && dirs+=("$d"); done
    ((${#dirs[@]})) || return 0
    find "${dirs[@]}" -type f \( -name '*.[ch]' -o -name '*.[ch]pp' -o -name '*.cc' -o -name '*.inc' \) | sort
  fi
}

bad=0
while IFS= read -r f; do
  head -n 3 "$f" | grep -q 'GENERATED' && continue
  if ! clang-format --dry-run -Werror "$f" >/dev/null 2>&1; then
    echo "  needs clang-format -i: $f"
    bad=$((bad + 1))
  fi
done < <(files "$@")
((bad == 0))
