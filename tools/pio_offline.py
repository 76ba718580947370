#!/usr/bin/env python3
"""Run PlatformIO with no registry access, from this checkout's own core dir.

    python3 tools/pio_offline.py test -e offline_native
    python3 tools/pio_offline.py run -e offline_uno
    python3 tools/pio_offline.py            # only prepare .pio-core/

PlatformIO 6.2 needs its core package tool-scons, which normally comes from the PlatformIO
registry. Here it is built from PyPI's scons into <repo>/.pio-core/packages/tool-scons, with
the metadata PlatformIO checks (package.json version, .piopm owner `platformio`). The core
dir is per checkout because PlatformIO remembers absolute paths in it. Upgrade checks and
telemetry are switched off: either would try the network.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CORE_DIR = REPO / ".pio-core"
SCONS_VERSION = "4.11.1"  # what PlatformIO 6.2.0 pins (dependencies.py: tool-scons ~4.41101.0)
SCONS_PKG_VERSION = "4.41101.0"

LAUNCHER = """\
# Launcher PlatformIO runs as `python scons.py ...` (made by tools/pio_offline.py).
import sys

from SCons.Script.Main import main

if __name__ == "__main__":
    sys.exit(main())
"""


def prepare_tool_scons(core_dir: Path = CORE_DIR) -> Path:
    """Install SCons from PyPI as PlatformIO's tool-scons package, unless already there."""
    pkg_dir = core_dir / "packages" / "tool-scons"
    manifest = pkg_dir / "package.json"
    if manifest.is_file() and (pkg_dir / "SCons").is_dir():
        if json.loads(manifest.read_text()).get("version") == SCONS_PKG_VERSION:
            return pkg_dir
    tmp_dir = pkg_dir.with_name("tool-scons.tmp")
    shutil.rmtree(tmp_dir, ignore_errors=True)
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--root-user-action=ignore",
         "--no-deps",
         "--target", str(tmp_dir), f"scons=={SCONS_VERSION}"],
        check=True,
    )  # fmt: skip
    (tmp_dir / "scons.py").write_text(LAUNCHER)
    (tmp_dir / "package.json").write_text(
        json.dumps({"name": "tool-scons", "version": SCONS_PKG_VERSION, "description": f"SCons {SCONS_VERSION}"})
    )
    spec = {"owner": "platformio", "id": None, "name": "tool-scons", "requirements": None, "uri": None}
    (tmp_dir / ".piopm").write_text(
        json.dumps({"type": "tool", "name": "tool-scons", "version": SCONS_PKG_VERSION, "spec": spec})
    )
    shutil.rmtree(pkg_dir, ignore_errors=True)
    tmp_dir.rename(pkg_dir)
    return pkg_dir


def offline_env(core_dir: Path = CORE_DIR) -> dict:
    """The environment for an offline `pio` call."""
    env = dict(os.environ)
    env.update(
        PLATFORMIO_CORE_DIR=str(core_dir),
        PLATFORMIO_DISABLE_UPGRADE_CHECK="true",
        PLATFORMIO_SETTING_ENABLE_TELEMETRY="no",
    )
    return env


def main(argv: list) -> int:
    prepare_tool_scons()
    if not argv:
        return 0
    return subprocess.call([sys.executable, "-m", "platformio", *argv], cwd=REPO, env=offline_env())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
