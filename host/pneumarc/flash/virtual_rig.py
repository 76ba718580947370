"""``host flash`` into a virtual rig: its board's image rebuilt against the header in ``build/flash/``
(``firmware/include`` untouched) and swapped into the rig, which restarts from it; an image that
did not compile the header is a build error, and a failed hash check puts the previous one back.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.flash.board import DEFAULT_ENV
from pneumarc.flash.build import Log, find_platformio, locked, run_build, write_atomic
from pneumarc.flash.check import FlashResult, check_reported, read_info_hash, wait_for_board, wait_for_info
from pneumarc.flash.header import HEADER_NAME, Header
from pneumarc.sim import rigs
from pneumarc.sim.board import NATIVE_LIBRARY

SIM_AVR_ENV = "offline_megaatmega2560"  # the env whose image the simavr board runs (sim/avr.mk)
ONE_CLIENT = "one client at a time: is host record or host monitor connected?"


def build_sim_image(header: Header, backend: str, build_root: Path | None = None, log: Log | None = None) -> Path:
    """Builds the virtual board's image (``libboard_native.so``, or the Mega ELF that ``board_avr``
    runs) against ``header`` in ``build/flash/sim-BACKEND/``, and returns its path."""
    root = (build_root or paths.build_dir() / "flash") / f"sim-{backend}"
    include = root / "include"
    if log is not None:
        log(f"building the {'native board' if backend == 'native' else 'Mega image'} in {root}")
    with locked(root):
        include.mkdir(parents=True, exist_ok=True)
        installed = include / HEADER_NAME
        changed = not installed.is_file() or installed.read_text(encoding="utf-8") != header.text
        if backend == "native":
            if changed:  # its mtime tells make to rebuild what includes it
                write_atomic(installed, header.text.encode())
            cxx = os.environ.get("SIM_CXX", "g++")
            library = root / NATIVE_LIBRARY
            what = "building the native board (make -C sim)"
            run_build(
                [
                    "make",
                    "-s",
                    "-C",
                    str(paths.REPO / "sim"),
                    f"OUT={root}",
                    f"SIM_CXX={cxx} -iquote {include}",
                    str(library),
                ],
                root / "build.log",
                what,
            )
            _check_compiled(what, installed, library, root / "obj")
            return library
        pio_dir = root / "pio"
        if changed:  # SCons does not see a header found through -iquote: start that build over
            shutil.rmtree(pio_dir, ignore_errors=True)
            write_atomic(installed, header.text.encode())
        env = dict(os.environ, PLATFORMIO_BUILD_DIR=str(pio_dir), PLATFORMIO_BUILD_FLAGS=f"-iquote {include}")
        pio = find_platformio(SIM_AVR_ENV, paths.REPO)
        run_build(
            [*pio, "run", "-d", str(paths.REPO), "-e", SIM_AVR_ENV],
            root / "build.log",
            f"building the Mega image (pio run -e {SIM_AVR_ENV})",
            cwd=paths.REPO,
            env=env,
        )
        elf = pio_dir / SIM_AVR_ENV / "firmware.elf"
        if not elf.is_file():
            raise PneumaError(f"building the Mega image: PlatformIO succeeded but wrote no {elf}")
        _check_compiled(f"building the Mega image (pio run -e {SIM_AVR_ENV})", installed, elf, pio_dir)
        return elf


def _check_compiled(what: str, header: Path, image: Path, objects: Path) -> None:
    """PneumaError, as a build error, when the build that made ``image`` did not compile ``header``:
    the image is older than the header, or a dependency file (``*.d``) under ``objects`` names
    another ``readout_weights.h`` (another checkout's or folder's) instead of it."""
    others = set()
    for dep in objects.rglob("*.d") if objects.is_dir() else ():
        try:
            text = dep.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        for name in re.findall(r"(\S*" + re.escape(HEADER_NAME) + r")\b", text):
            if Path(name) != header:
                others.add(name)
    if others:
        raise PneumaError(
            f"{what} did not compile the new header {header}: its dependency files name "
            f"{', '.join(sorted(others))} (a build folder of another checkout?); delete "
            f"{objects} and flash again"
        )
    if image.stat().st_mtime_ns < header.stat().st_mtime_ns:
        raise PneumaError(
            f"{what} did not compile the new header {header}: {image.name} is older than it; "
            f"delete {image.parent} and flash again"
        )


def find_rig(url: str, env: str | None, rigs_dir: Path = rigs.RIGS_DIR) -> rigs.RigEntry:
    """The ``host sim`` serving ``url``; PneumaError when there is none or ``env`` is not its board's."""
    rig = rigs.find(url, rigs_dir)
    if env is not None and not (rig.backend == "avr" and env in (DEFAULT_ENV, SIM_AVR_ENV)):
        raise PneumaError(
            f"--env {env}: a virtual rig's board is built for its backend ({rig.backend}: "
            f"{'the Mega image' if rig.backend == 'avr' else 'the firmware core on the PC'}); "
            "drop --env"
        )
    return rig


def flash_virtual_rig(
    header: Header,
    url: str,
    env: str | None = None,
    log: Log = print,
    rigs_dir: Path = rigs.RIGS_DIR,
    build_root: Path | None = None,
    previous_hash: int | None = None,
) -> FlashResult:
    """Flashes the virtual rig serving ``url`` (``socket://127.0.0.1:PORT``, the first line
    ``host sim`` prints).

    The image of the rig's board is built against the header in ``build/flash/`` (the native
    board with ``make -C sim``, the Mega image with PlatformIO's offline env; the header's folder
    is searched first with ``-iquote``, so ``firmware/include`` is not touched) and replaces the
    copy the rig runs (:mod:`pneumarc.sim.rigs`). A failed build, or one that did not compile the
    new header (the image is older than it, or a dependency file names another one), leaves the
    rig's image as it was; a hash check that fails puts the previous image back and resets the
    board into it."""
    started = time.monotonic()
    rig = rigs.find(url, rigs_dir)
    if env is not None and not (rig.backend == "avr" and env in (DEFAULT_ENV, SIM_AVR_ENV)):
        raise PneumaError(
            f"--env {env}: a virtual rig's board is built for its backend ({rig.backend}: "
            f"{'the Mega image' if rig.backend == 'avr' else 'the firmware core on the PC'}); "
            "drop --env"
        )
    try:
        previous, _ = read_info_hash(url, 3.0)
    except PneumaError as e:
        raise PneumaError(
            f"cannot reach the virtual rig's board before flashing it: {e} (one client at a time: "
            "is host record or host monitor connected?)"
        ) from None
    target = f"virtual rig ({rig.backend} board, host sim pid {rig.pid})"
    log(f"flashing {target} at {url} with {header.describe()}")
    built = build_sim_image(header, rig.backend, build_root, log)
    image = rig.images[0]
    if not image.parent.is_dir():
        raise PneumaError(f"{url}: the rig's image folder {image.parent} is gone (was build/sim cleaned?)")
    if image.suffix != built.suffix:
        raise PneumaError(
            f"{url}: the rig runs {image.name}, an image of an older checkout, and this one builds "
            f"{built.name}: restart host sim"
        )
    mode = 0o755 if rig.backend == "native" else 0o644
    previous_image = image.read_bytes()
    write_atomic(image, built.read_bytes(), mode=mode)
    log(
        f"built {built.relative_to(paths.REPO) if built.is_relative_to(paths.REPO) else built}; "
        "installed it as the rig's image; resetting the board"
    )
    try:
        info = wait_for_info(url, 10.0)
        reported = int(info.fields["weights_hash"])
        check_reported(reported, header, f"the virtual rig at {url}")
    except PneumaError as e:
        raise PneumaError(f"{e}; {_restore_image(image, previous_image, mode, url, previous)}") from None
    return FlashResult(url, target, header, previous, reported, time.monotonic() - started, info)


def _restore_image(image: Path, data: bytes, mode: int, url: str, previous_hash: int) -> str:
    """Puts the rig's previous image back and resets the board into it; says how that went."""
    write_atomic(image, data, mode=mode)
    try:
        now = wait_for_board(url, 10.0)
    except PneumaError as e:
        return f"the previous image is back in place, but the board did not answer from it: {e}"
    if now != previous_hash:
        return f"the previous image is back in place, but the board reports 0x{now:08X}, not its 0x{previous_hash:08X}"
    return f"the previous image is back and running (weights hash 0x{now:08X})"
