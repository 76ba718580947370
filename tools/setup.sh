#!/usr/bin/env bash
# Idempotent, non-interactive setup for a fresh Debian machine (as root or with sudo):
#   1. Debian packages: toolchains, Arduino core, simavr, googletest, clang-format (only the missing ones)
#   2. Python packages from requirements-dev.txt (into .venv/ if the system Python is externally managed)
#   3. the offline PlatformIO core dir .pio-core/ (tool-scons from PyPI; see tools/pio_offline.py)
# Takes a few seconds when everything is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(g++ gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev libgtest-dev clang-format)
PY=${PYTHON:-python3}

step() { printf '[setup] %-44s %s\n' "$1" "$2"; }
now() { echo "${EPOCHREALTIME/./}"; }  # microseconds
since() { local us=$(($(now) - $1)); printf '%d.%d s' $((us / 1000000)) $((us / 100000 % 10)); }

apt_install() {  # installs the given packages, running apt-get update first
  local sudo=()
  if [ "$(id -u)" -ne 0 ]; then sudo=(sudo -n); fi
  export DEBIAN_FRONTEND=noninteractive
  "${sudo[@]}" apt-get update -qq
  "${sudo[@]}" apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

t=$(now)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed' || missing+=("$pkg")
done
if ((${#missing[@]})); then apt_install "${missing[@]}"; fi
step "apt: ${#missing[@]} missing package(s) installed" "$(since "$t")"

t=$(now)
if [ -x .venv/bin/python ]; then
  PY=.venv/bin/python
elif ! "$PY" -c 'import os, sys, sysconfig
managed = os.path.exists(os.path.join(sysconfig.get_path("stdlib"), "EXTERNALLY-MANAGED"))
sys.exit(1 if managed and sys.prefix == sys.base_prefix else 0)'; then
  "$PY" -c 'import ensurepip' 2>/dev/null || apt_install python3-venv
  "$PY" -m venv .venv
  PY=.venv/bin/python
fi
"$PY" -m pip install -q --disable-pip-version-check --root-user-action=ignore -r requirements-dev.txt
# The host package itself, editable: it reads the wire format from this checkout's shared/.
if ! "$PY" -c 'import pathlib, sys, pneumarc
sys.exit(pathlib.Path(pneumarc.__file__).resolve().parent != pathlib.Path("host/pneumarc").resolve())' 2>/dev/null; then
  "$PY" -m pip install -q --disable-pip-version-check --root-user-action=ignore --no-deps -e .
fi
# pyenv finds a new console script (`host`) only after a rehash, which `python -m pip` skips.
if command -v pyenv >/dev/null 2>&1; then pyenv rehash || true; fi
step "pip: requirements-dev.txt and the host package ($PY)" "$(since "$t")"

t=$(now)
"$PY" tools/pio_offline.py
step "PlatformIO offline core dir (.pio-core)" "$(since "$t")"
