"""``host flash`` as a library: a readout header into the firmware, onto a board, and checked there.

:func:`flash` takes a weights header (a ``host train --out`` folder, its ``model.json``, a header
file, or by default the project's own ``firmware/include/readout_weights.h``), checks it
(:func:`pneumarc.train.parse_header`: a header of another weights format, made for an
incompatible firmware, or whose stated hash is not its numbers', is refused before anything is
written) and flashes it:

- **A real board** (a device path such as ``/dev/ttyACM0``; by default ``$PNEUMARC_PORT`` or the
  one Arduino plugged in): the header is installed as the project's
  ``firmware/include/readout_weights.h`` (the previous one is kept in memory and in
  ``build/flash/previous_readout_weights.h``), then ``pio run -e ENV -t upload --upload-port
  PORT`` builds and uploads. If PlatformIO fails, the previous header is put back and the error
  names the build's last error line (the whole output is in ``build/flash/pio.log``). The stock
  envs (``megaatmega2560``, ``uno``) need PlatformIO's registry once, as any PlatformIO user
  has; the ``offline_*`` twins of this repository build through ``tools/pio_offline.py`` but
  cannot upload (their platform has no uploader), so they are for checking that a header builds.
- **A virtual rig** (``socket://127.0.0.1:PORT``, the first line ``host sim`` prints): the image
  of the rig's board is built against the header in ``build/flash/`` (the native board with
  ``make -C sim``, the Mega image with PlatformIO's offline env; the header's folder is searched
  first with ``-iquote``, so ``firmware/include`` is not touched) and replaces the copy the rig
  runs (:mod:`pneumarc.sim.rigs`). A failed build, or one that did not compile the new header
  (the image is older than it, or a dependency file names another one), leaves the rig's image
  as it was; a hash check that fails puts the previous image back and resets the board into it.

Either way the board is then reset by opening its port, as after an upload, and its info frame
must report the header's ``kReadoutWeightsHash``: the firmware computes that hash of the model
it actually runs (``verifyDefaultReadoutModel``), so a match shows the new weights are live.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pneumarc import paths
from pneumarc.device import connect
from pneumarc.errors import PneumaError
from pneumarc.ports import resolve_port
from pneumarc.sim import rigs
from pneumarc.sim.board import NATIVE_LIBRARY
from pneumarc.train.header import ParsedHeader, generate_header, parse_header

try:
    import fcntl
except ImportError:  # Windows: no flock; two flashes of two virtual rigs at once are not guarded there
    fcntl = None

DEFAULT_ENV = "megaatmega2560"
HEADER_IN_PROJECT = Path("firmware") / "include" / "readout_weights.h"
HEADER_NAME = "readout_weights.h"
PIO_ENV_VAR = "PNEUMARC_PIO"  # the PlatformIO command to run, e.g. "python3 -m platformio"
REBOOT_TIMEOUT_S = 15.0  # how long the board may take to answer after the upload
BUILD_TIMEOUT_S = 900.0
SIM_AVR_ENV = "offline_megaatmega2560"  # the env whose image the simavr board runs (sim/avr.mk)
INSTALL_HINT = ("install it with `pip install platformio` (https://docs.platformio.org/en/latest/core/installation/), "
                f"or set ${PIO_ENV_VAR} to its command")

Log = Callable[[str], None]


@dataclass(frozen=True)
class Header:
    """A weights header to flash: its text, where it came from, and its numbers."""

    text: str
    source: str
    parsed: ParsedHeader

    @property
    def hash(self) -> int:
        return self.parsed.hash

    def describe(self) -> str:
        m = self.parsed.model
        pouches = ",".join(f"P{s + 1}" for s in m.sensors)
        kind = "trained" if self.parsed.trained else "untrained"
        return f"{self.source} ({kind}, {pouches} x {m.lags} lags, weights hash 0x{self.hash:08X})"


@dataclass(frozen=True)
class FlashResult:
    """What :func:`flash` did."""

    url: str
    target: str  # "megaatmega2560 on /dev/ttyACM0", "virtual rig (native board)"
    header: Header
    previous_hash: int | None  # the board's weights hash before, when it was read
    reported_hash: int  # what the board's info frame says now (== header.hash)
    seconds: float


def read_header(model: str | os.PathLike[str] | None, project: Path = paths.REPO) -> Header:
    """The header to flash: ``model`` is a ``host train --out`` folder (its ``readout_weights.h``,
    else its ``model.json``), a ``model.json``, a header file, or None for the project's own
    ``firmware/include/readout_weights.h``. PneumaError for anything that is not a header of
    this firmware's weights format."""
    if model is None:
        path = project / HEADER_IN_PROJECT
    else:
        path = Path(model)
        if path.is_dir():
            path = path / HEADER_NAME if (path / HEADER_NAME).is_file() else path / "model.json"
    if path.suffix == ".json":
        from pneumarc.train.pipeline import load

        readout = load(path)
        if readout.quantised is None:
            raise PneumaError(f"{path}: no header: {readout.fixed_unavailable}")
        text = generate_header(readout)
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise PneumaError(f"{path} not found (give a `host train --out` folder, its model.json or a "
                              "readout_weights.h)") from None
        except (OSError, UnicodeDecodeError) as e:
            raise PneumaError(f"{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    return Header(text, str(path), parse_header(text, str(path)))


_LD = re.compile(r"(?:^|[/\\])ld(?:\.exe)?: ")


def last_error_line(output: str) -> str:
    """The line of a build's output that says what went wrong: the last compiler, linker or
    PlatformIO ``error`` line (not SCons' ``*** [target] Error 1`` or make's echo), and for
    ``collect2: error: ld returned 1`` the linker's own last message; else the last line."""
    lines = [ln.strip() for ln in output.splitlines() if ln.strip()]
    errors = [j for j, ln in enumerate(lines) if re.search(r"\berror\b", ln, re.I) and not ln.startswith("*** [")
              and not ln.startswith("=") and "[FAILED]" not in ln and not re.match(r"make(\[\d+\])?: \*\*\*", ln)]
    if not errors:
        return lines[-1] if lines else "no output"
    j = errors[-1]
    if re.match(r"collect2(?:\.exe)?: error: ld returned", lines[j]):
        ld = [ln for ln in lines[:j] if _LD.search(ln)]
        if ld:
            return "ld: " + _LD.split(ld[-1], maxsplit=1)[-1]
    return lines[j]


def _has_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def find_platformio(env: str, project: Path = paths.REPO, environ: dict[str, str] | None = None,
                    which: Callable[[str], str | None] | None = None,
                    has_module: Callable[[str], bool] | None = None) -> list[str]:
    """The PlatformIO command line for ``env``: ``$PNEUMARC_PIO`` if set; for an ``offline_*``
    env, this checkout's ``tools/pio_offline.py``; else ``pio`` or ``platformio`` on PATH, else
    ``python -m platformio``. PneumaError (saying how to install it) when there is none. The
    offline helper is the project's ``tools/pio_offline.py``, else this checkout's."""
    environ = os.environ if environ is None else environ
    which = shutil.which if which is None else which
    has_module = _has_module if has_module is None else has_module
    override = environ.get(PIO_ENV_VAR, "").strip()
    if override:
        argv = shlex.split(override)
        if which(argv[0]) is None and not Path(argv[0]).is_file():
            raise PneumaError(f"${PIO_ENV_VAR} is {override!r}, but {argv[0]} is not a command here")
        return argv
    if env.startswith("offline_"):  # the project's helper (its core dir), else this checkout's
        script = next((p for p in (project / "tools" / "pio_offline.py", paths.REPO / "tools" / "pio_offline.py")
                       if p.is_file()), None)
        if script is None:
            raise PneumaError(f"--env {env} is one of this repository's offline twins, but tools/pio_offline.py "
                              "is missing")
        if not has_module("platformio"):
            raise PneumaError(f"PlatformIO is not installed for {sys.executable}: {INSTALL_HINT}")
        return [sys.executable, str(script)]
    for name in ("pio", "platformio"):
        found = which(name)
        if found:
            return [found]
    if has_module("platformio"):
        return [sys.executable, "-m", "platformio"]
    raise PneumaError(f"PlatformIO is not installed (no pio or platformio on PATH): {INSTALL_HINT}")


def _run(argv: list[str], log_path: Path, what: str, cwd: Path | None = None,
         env: dict[str, str] | None = None) -> None:
    """Runs a build; PneumaError with its last error line when it fails. Output goes to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(log_path, "w", encoding="utf-8") as log:
            done = subprocess.run(argv, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, text=True,
                                  timeout=BUILD_TIMEOUT_S)
    except FileNotFoundError:
        raise PneumaError(f"{what}: {argv[0]} is not installed") from None
    except subprocess.TimeoutExpired:
        raise PneumaError(f"{what}: took over {BUILD_TIMEOUT_S:g} s (log: {log_path})") from None
    if done.returncode != 0:
        text = log_path.read_text(encoding="utf-8", errors="replace")
        raise PneumaError(f"{what} failed: {last_error_line(text)} (log: {log_path})")


def _write_atomic(path: Path, data: bytes, mode: int | None = None) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    if mode is not None:
        os.chmod(tmp, mode)
    os.replace(tmp, path)


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """One build at a time in ``folder`` (two ``host flash`` of two rigs share it)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as f:
        if fcntl is None:
            yield
            return
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _read_info_hash(url: str, timeout_s: float) -> tuple[int, str]:
    """Connects (which resets the board) and returns the info frame's weights hash and board name."""
    with connect(url, info_timeout_s=timeout_s) as device:
        return int(device.info.fields["weights_hash"]), device.info.board


def _wait_for_board(url: str, timeout_s: float) -> int:
    """The weights hash the board reports once it answers again after the upload."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return _read_info_hash(url, min(3.0, timeout_s))[0]
        except PneumaError as e:
            if time.monotonic() >= deadline:
                raise PneumaError(f"flashed, but the board did not answer afterwards: {e}") from None
            time.sleep(0.5)


def _check_reported(reported: int, header: Header, where: str) -> None:
    if reported != header.hash:
        raise PneumaError(f"{where} reports weights hash 0x{reported:08X} after flashing, the header "
                          f"0x{header.hash:08X}: the new weights are not running")


# --- the virtual rig ----------------------------------------------------------------------------
def build_sim_image(header: Header, backend: str, build_root: Path | None = None, log: Log | None = None) -> Path:
    """Builds the virtual board's image (``libboard_native.so``, or the Mega ELF that ``board_avr``
    runs) against ``header`` in ``build/flash/sim-BACKEND/``, and returns its path."""
    root = (build_root or paths.REPO / "build" / "flash") / f"sim-{backend}"
    include = root / "include"
    if log is not None:
        log(f"building the {'native board' if backend == 'native' else 'Mega image'} in {root}")
    with _locked(root):
        include.mkdir(parents=True, exist_ok=True)
        installed = include / HEADER_NAME
        changed = not installed.is_file() or installed.read_text(encoding="utf-8") != header.text
        if backend == "native":
            if changed:  # its mtime tells make to rebuild what includes it
                _write_atomic(installed, header.text.encode())
            cxx = os.environ.get("SIM_CXX", "g++")
            library = root / NATIVE_LIBRARY
            what = "building the native board (make -C sim)"
            _run(["make", "-s", "-C", str(paths.REPO / "sim"), f"OUT={root}", f"SIM_CXX={cxx} -iquote {include}",
                  str(library)], root / "build.log", what)
            _check_compiled(what, installed, library, root / "obj")
            return library
        pio_dir = root / "pio"
        if changed:  # SCons does not see a header found through -iquote: start that build over
            shutil.rmtree(pio_dir, ignore_errors=True)
            _write_atomic(installed, header.text.encode())
        env = dict(os.environ, PLATFORMIO_BUILD_DIR=str(pio_dir), PLATFORMIO_BUILD_FLAGS=f"-iquote {include}")
        pio = find_platformio(SIM_AVR_ENV, paths.REPO)
        _run([*pio, "run", "-d", str(paths.REPO), "-e", SIM_AVR_ENV], root / "build.log",
             f"building the Mega image (pio run -e {SIM_AVR_ENV})", cwd=paths.REPO, env=env)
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
        raise PneumaError(f"{what} did not compile the new header {header}: its dependency files name "
                          f"{', '.join(sorted(others))} (a build folder of another checkout?); delete "
                          f"{objects} and flash again")
    if image.stat().st_mtime_ns < header.stat().st_mtime_ns:
        raise PneumaError(f"{what} did not compile the new header {header}: {image.name} is older than it; "
                          f"delete {image.parent} and flash again")


def flash_virtual_rig(header: Header, url: str, env: str | None = None, log: Log = print,
                      rigs_dir: Path = rigs.RIGS_DIR, build_root: Path | None = None) -> FlashResult:
    """Flashes the virtual rig serving ``url`` (see the module docstring)."""
    started = time.monotonic()
    rig = rigs.find(url, rigs_dir)
    if env is not None and not (rig.backend == "avr" and env in (DEFAULT_ENV, SIM_AVR_ENV)):
        raise PneumaError(f"--env {env}: a virtual rig's board is built for its backend ({rig.backend}: "
                          f"{'the Mega image' if rig.backend == 'avr' else 'the firmware core on the PC'}); "
                          "drop --env")
    try:
        previous, _ = _read_info_hash(url, 3.0)
    except PneumaError as e:
        raise PneumaError(f"cannot reach the virtual rig's board before flashing it: {e} (one client at a time: "
                          "is host record or host monitor connected?)") from None
    target = f"virtual rig ({rig.backend} board, host sim pid {rig.pid})"
    log(f"flashing {target} at {url} with {header.describe()}")
    built = build_sim_image(header, rig.backend, build_root, log)
    image = rig.images[0]
    if not image.parent.is_dir():
        raise PneumaError(f"{url}: the rig's image folder {image.parent} is gone (was build/sim cleaned?)")
    if image.suffix != built.suffix:
        raise PneumaError(f"{url}: the rig runs {image.name}, an image of an older checkout, and this one builds "
                          f"{built.name}: restart host sim")
    mode = 0o755 if rig.backend == "native" else 0o644
    previous_image = image.read_bytes()
    _write_atomic(image, built.read_bytes(), mode=mode)
    log(f"built {built.relative_to(paths.REPO) if built.is_relative_to(paths.REPO) else built}; "
        "installed it as the rig's image; resetting the board")
    try:
        reported = _wait_for_board(url, 10.0)
        _check_reported(reported, header, f"the virtual rig at {url}")
    except PneumaError as e:
        raise PneumaError(f"{e}; {_restore_image(image, previous_image, mode, url, previous)}") from None
    return FlashResult(url, target, header, previous, reported, time.monotonic() - started)


def _restore_image(image: Path, data: bytes, mode: int, url: str, previous_hash: int) -> str:
    """Puts the rig's previous image back and resets the board into it; says how that went."""
    _write_atomic(image, data, mode=mode)
    try:
        now = _wait_for_board(url, 10.0)
    except PneumaError as e:
        return f"the previous image is back in place, but the board did not answer from it: {e}"
    if now != previous_hash:
        return (f"the previous image is back in place, but the board reports 0x{now:08X}, not its "
                f"0x{previous_hash:08X}")
    return f"the previous image is back and running (weights hash 0x{now:08X})"


# --- a real board ------------------------------------------------------------------------------
def _check_port(url: str) -> None:
    """Opens and closes the port, so that a missing or busy one is said before anything is built
    (pneumarc.device's messages)."""
    from pneumarc.device import _open

    _open(url).close()


def flash_board(header: Header, url: str, env: str = DEFAULT_ENV, project: Path = paths.REPO,
                log: Log = print, reboot_timeout_s: float = REBOOT_TIMEOUT_S) -> FlashResult:
    """Installs ``header`` in ``project``, builds and uploads ``env`` with PlatformIO to the board
    at ``url`` and checks its info frame (see the module docstring)."""
    started = time.monotonic()
    if "://" in url:
        raise PneumaError(f"{url}: PlatformIO uploads to a serial device (e.g. /dev/ttyACM0), not to a URL")
    installed = project / HEADER_IN_PROJECT
    if not (project / "platformio.ini").is_file() or not installed.parent.is_dir():
        raise PneumaError(f"{project}: not a PneumaRC PlatformIO project (no platformio.ini or "
                          f"{HEADER_IN_PROJECT.parent})")
    pio = find_platformio(env, project)
    _check_port(url)
    try:
        previous = installed.read_bytes()
    except FileNotFoundError:
        previous = None
    work = project / "build" / "flash"
    work.mkdir(parents=True, exist_ok=True)
    new = header.text.encode()
    target = f"{env} on {url}"
    log(f"flashing {target} with {header.describe()}")
    if previous != new:
        if previous is not None:
            _write_atomic(work / "previous_readout_weights.h", previous)
        _write_atomic(installed, new)
        log(f"installed it as {HEADER_IN_PROJECT} (the previous one is build/flash/previous_readout_weights.h; "
            "in a git checkout, `git checkout firmware/include/readout_weights.h` restores the default)")
    argv = [*pio, "run", "-d", str(project), "-e", env, "-t", "upload", "--upload-port", url]
    log(f"building and uploading: {shlex.join(argv)}")
    try:
        _run(argv, work / "pio.log", f"pio run -e {env} -t upload", cwd=project)
    except BaseException as e:
        if previous != new:
            if previous is None:
                installed.unlink(missing_ok=True)
            else:
                _write_atomic(installed, previous)
        if isinstance(e, PneumaError):
            kept = "the previous header is back in place" if previous is not None else "no header left installed"
            raise PneumaError(f"{e}; {kept}") from None
        raise
    log("uploaded; waiting for the board to boot")
    reported = _wait_for_board(url, reboot_timeout_s)
    _check_reported(reported, header, f"the board on {url}")
    return FlashResult(url, target, header, None, reported, time.monotonic() - started)


def flash(model: str | os.PathLike[str] | None = None, *, port: str | None = None, env: str | None = None,
          project: Path = paths.REPO, log: Log = print) -> FlashResult:
    """Flashes the header ``model`` names (:func:`read_header`) onto the board at ``port`` (a
    device, or a virtual rig's ``socket://`` URL; default ``$PNEUMARC_PORT`` or the one Arduino
    plugged in) and checks that it runs it. PneumaError, one line, for anything that fails; a
    failed build or upload leaves the previous header (or rig image) in place."""
    header = read_header(model, project)
    url = resolve_port(port)
    if rigs.socket_port(url) is not None:
        return flash_virtual_rig(header, url, env, log)
    return flash_board(header, url, env or DEFAULT_ENV, project, log)


__all__ = ["DEFAULT_ENV", "FlashResult", "Header", "build_sim_image", "find_platformio", "flash", "flash_board",
           "flash_virtual_rig", "last_error_line", "read_header"]
