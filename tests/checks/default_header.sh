#!/usr/bin/env bash
# The checked-in readout weights are what `host train` makes from the project's own fixture.
#
#   bash tests/checks/default_header.sh [HEADER]   # prints what differs, then `N passed, N failed`
#
# HEADER defaults to firmware/include/readout_weights.h (another path: to see a copy fail).
# firmware/include/readout_weights.h is generated (its banner names the command) from the
# virtual-rig trial in shared/fixtures/ (README.md there says how that trial was recorded).
# This trains again on that trial, exactly as the banner says, and fails unless the header on
# disk is the result byte for byte: weights, hash and comments alike. After re-recording the
# fixture or changing the training, regenerate it from the repository root with
#
#   host train shared/fixtures/vrig_sealed_p2_circular --header firmware/include/readout_weights.h --overwrite
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1
export PYTHONPATH="$PWD/host${PYTHONPATH:+:$PYTHONPATH}"

FIXTURE=shared/fixtures/vrig_sealed_p2_circular
HEADER=${1:-firmware/include/readout_weights.h}
# The banner's command, from the banner's folder (the repository root): the trial's path is part of it.
if python3 -m pneumarc.cli train "$FIXTURE" --sensors 1,2,3,4,5 --lags 20 --alpha 0.01 --check "$HEADER"; then
  echo "1 passed, 0 failed"
else
  echo "default_header: $HEADER is not what \`host train $FIXTURE\` generates (see above)" >&2
  echo "0 passed, 1 failed"
  exit 1
fi
