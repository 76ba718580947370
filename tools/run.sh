#!/usr/bin/env bash
# The project's main command:  bash tools/run.sh
#
# Sets up, builds the firmware for both boards (flash and RAM), then runs one trial on the
# virtual rig end to end (the real firmware on a simulated board, the lab's calibrated twin
# as the arm; tools/demo_trial.py until `host record` lands) and compares the twin's pouch
# diversity with the paper's. No hardware, nothing to configure.
set -euo pipefail
cd "$(dirname "$0")/.."

bash tools/setup.sh
if [ -x .venv/bin/python ]; then export PATH="$PWD/.venv/bin:$PATH"; fi
for env in offline_megaatmega2560 offline_uno; do
  echo
  echo "==> firmware: $env"
  python3 tools/pio_offline.py run -e "$env" | grep -E '^(RAM|Flash):|FAILED|[Ee]rror' || true
done
echo
echo "==> virtual rig: building the board processes"
make -s -C sim native avr
echo
echo "==> a trial on the virtual rig"
python3 -u tools/demo_trial.py --backend native --topology sealed --p0 1 --seconds 30
if [ -f tools/check_twin_diversity.py ]; then
  echo
  echo "==> the twin's pouch diversity beside the paper's (200 s circular trials, P0 = 1 psi)"
  python3 -u tools/check_twin_diversity.py
fi
