#!/usr/bin/env bash
# The paper's study, small, end to end on the virtual rig:  bash tools/study_demo.sh [OUT]
#
# 1. host campaign OUT/campaign --preset demo: 12 matched trials of 60 s (coupled and sealed x
#    axial, circular, triangular x P0 1 and 3 psi, p_max 10 psi) on the virtual rig, two at once
#    (about 3.5 minutes here);
# 2. host study on them: Table 2 beside the paper's, the sensor subsets found, and the whole
#    report in OUT/campaign/report/ (report.md, study.json, the figures);
# 3. when the lab's logs are here (../shared/data/lab/), host import them (layouts inferred from the data)
#    and host study them: OUT/lab/report/.
#
# OUT defaults to build/study_demo and is recorded afresh each time; STUDY_DEMO_RESUME=1 keeps
# what is there and records only what is missing (host campaign resumes). Needs the native board
# (make -C sim native; tools/run.sh builds it first).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -x .venv/bin/python ]; then export PATH="$PWD/.venv/bin:$PATH"; fi
export PYTHONPATH="$PWD/host${PYTHONPATH:+:$PYTHONPATH}"  # this checkout's pneumarc, whichever pip installed

OUT=${1:-build/study_demo}
LAB=../shared/data/lab
host() { python3 -m pneumarc.cli "$@"; }
now() { echo "${EPOCHREALTIME/./}"; }
secs() { local us=$(($(now) - $1)); printf '%d.%d s' $((us / 1000000)) $((us / 100000 % 10)); }

start=$(now)
make -s -C sim native
if [ "${STUDY_DEMO_RESUME:-0}" != 1 ] && [ -e "$OUT/campaign" ]; then rm -rf "$OUT/campaign"; fi
mkdir -p "$OUT"

echo "==> host campaign $OUT/campaign --preset demo"
t=$(now)
host campaign "$OUT/campaign" --preset demo
echo "    campaign: $(secs "$t")"

echo
echo "==> host study $OUT/campaign"
t=$(now)
host study "$OUT/campaign" --out "$OUT/campaign/report" --overwrite --title "The demo campaign on the virtual rig"
echo "    study: $(secs "$t"); the report: $OUT/campaign/report/report.md"

if [ -d "$LAB" ]; then
  echo
  echo "==> the lab's logs: host import, then host study"
  t=$(now)
  mkdir -p "$OUT/lab"
  # No preset: the importer infers each day's layout and sensing column from the data, and says why.
  host import "$LAB/oct16_circular_1-sensing-column.csv" --out "$OUT/lab/oct16_circular" --overwrite
  host import "$LAB/oct16_elliptical_1.csv" --out "$OUT/lab/oct16_elliptical" --overwrite
  host import "$LAB/oct23_experiment_1.csv" --out "$OUT/lab/oct23_experiment_1" --overwrite
  host import "$LAB/oct25_cleaned_experiment_1.csv" --waveform axial --out "$OUT/lab/oct25_axial" --overwrite
  host study "$OUT/lab" --out "$OUT/lab/report" --overwrite --title "The lab's logs (../shared/data/lab)"
  echo "    lab: $(secs "$t"); the report: $OUT/lab/report/report.md"
else
  echo
  echo "==> the lab's logs are not here ($LAB): skipped"
fi
echo
echo "study demo: $(secs "$start")"
