"""The project and build folders (pneumarc.paths): the checkout by default, ``$PNEUMARC_PROJECT``
and ``$PNEUMARC_BUILD_DIR`` when set, as the board builds, ``host flash`` and the virtual rigs'
registry see them. Each case runs in a fresh process, where pneumarc reads the settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from pneumarc.sim.spawn import package_env

CHECKOUT = Path(__file__).resolve().parents[2]
WEIGHTS = CHECKOUT / "tests" / "sim" / "weights" / "p1p2p5"

SHOW = """
import json
from pneumarc import paths
from pneumarc.sim import board, rigs
print(json.dumps({"project": str(paths.REPO), "build": str(paths.build_dir()), "board": str(board.BUILD_DIR),
                  "rigs": str(rigs.RIGS_DIR), "wire": str(paths.WIRE_FORMAT)}))
"""

REGISTER = """
import sys
from pneumarc.sim import rigs
from pneumarc.sim.board import ReflashableCommand
image = sys.argv[1]
print(rigs.register("socket://127.0.0.1:" + sys.argv[2], "native", ReflashableCommand([image], [image])))
"""


def run(code_or_args: str | list[str], settings: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PNEUMARC_PROJECT", "PNEUMARC_BUILD_DIR")}
    cmd = (
        [sys.executable, "-m", "pneumarc.cli", *code_or_args]
        if isinstance(code_or_args, list)
        else [sys.executable, "-c", code_or_args, *args]
    )
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, cwd="/", env=package_env({**env, **settings})
    )


def shown(settings: dict[str, str]) -> dict[str, str]:
    done = run(SHOW, settings)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_the_folders_default_to_the_checkout_the_package_sits_in() -> None:
    assert shown({}) == {
        "project": str(CHECKOUT),
        "build": str(CHECKOUT / "build"),
        "board": str(CHECKOUT / "build" / "sim"),
        "rigs": str(CHECKOUT / "build" / "sim" / "rigs"),
        "wire": str(CHECKOUT / "shared" / "wire_format.json"),
    }


def test_the_build_folder_follows_the_project(tmp_path: Path) -> None:
    got = shown({"PNEUMARC_PROJECT": str(tmp_path)})
    assert got["project"] == str(tmp_path) and got["rigs"] == str(tmp_path / "build" / "sim" / "rigs")


def test_the_rigs_registry_is_written_and_read_under_the_build_dir_setting(tmp_path: Path) -> None:
    build = tmp_path / "state"
    settings = {"PNEUMARC_BUILD_DIR": str(build)}
    got = shown(settings)
    assert (got["project"], got["build"], got["board"]) == (str(CHECKOUT), str(build), str(build / "sim"))
    # Read: host flash looks up the virtual rig of a socket:// port in the registry there.
    done = run(["flash", "--port", "socket://127.0.0.1:9", "--model", str(WEIGHTS)], settings)
    assert done.returncode == 2 and f"({build / 'sim' / 'rigs' / '9.json'} is missing)" in done.stderr, done.stderr
    # Written: an entry registered with the default folder lands there, not in the checkout.
    image = tmp_path / "libboard_native.so"
    image.write_bytes(b"")
    done = run(REGISTER, settings, str(image), "9")
    assert done.returncode == 0, done.stderr
    entry = build / "sim" / "rigs" / "9.json"
    assert done.stdout.strip() == str(entry) and json.loads(entry.read_text())["images"] == [str(image)]
    assert not (CHECKOUT / "build" / "sim" / "rigs" / "9.json").exists()
    # ... and read back: its process (that python) is gone, which host flash now says.
    done = run(["flash", "--port", "socket://127.0.0.1:9", "--model", str(WEIGHTS)], settings)
    assert done.returncode == 2 and "the virtual rig that served it (host sim, pid" in done.stderr, done.stderr
