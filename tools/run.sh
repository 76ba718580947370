#!/usr/bin/env bash
# The project's main command:  bash tools/run.sh
#
# Will run the whole job on the virtual rig (the real firmware against the lab's calibrated
# twin of the arm) once that lands (issue 3). Until then it does the part that exists: sets
# up, builds the firmware for both boards (printing flash and RAM) and runs the simavr
# benchmark of the on-chip readout and tick (cycles, microseconds, share of the 10 ms tick).
set -euo pipefail
cd "$(dirname "$0")/.."

bash tools/setup.sh
if [ -x .venv/bin/python ]; then export PATH="$PWD/.venv/bin:$PATH"; fi
echo
echo "PneumaRC: the virtual rig is not built yet (issue 3); building and benchmarking the firmware."
for env in offline_megaatmega2560 offline_uno; do
  echo
  echo "==> build $env"
  python3 tools/pio_offline.py run -e "$env" | grep -E '^(RAM|Flash):|SUCCESS|FAILED|[Ee]rror'
done
echo
echo "==> simavr benchmark"
bash tools/simavr/bench.sh | grep -vE '^(ok|PASS) '
