#!/usr/bin/env bash
# The project's main command:  bash tools/run.sh
#
# Sets up, builds the firmware for both boards (flash and RAM), then on the virtual rig (the real
# firmware on a simulated board, the lab's calibrated twin as the arm) runs the project's loop
# end to end: record a trial with mocap, train the paper's readout, flash it to the simulated
# board, record again and compare the chip's estimate with the host's; then a small campaign of
# the paper's matched trials and its study report. No hardware, nothing to configure.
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
echo "==> the full loop on the virtual rig: host record, host train, host flash, host record again"
python3 -u tools/full_loop.py
echo
echo "==> the paper's study, small: host campaign (12 trials of 60 s) and host study"
bash tools/study_demo.sh
echo
echo "The full 36-trial campaign (200 s each, as the paper) and its study:"
echo "  host campaign build/campaign && host study build/campaign --out build/campaign/report"
