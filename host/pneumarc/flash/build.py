"""The builds ``host flash`` runs: PlatformIO's command line found, a build run into its log and
its last error line reported, and what it installs written atomically under a lock.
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
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

from pneumarc import paths
from pneumarc.errors import PneumaError

if sys.platform != "win32":  # Windows has no flock: two flashes of two virtual rigs at once are not guarded there
    import fcntl

PIO_ENV_VAR = "PNEUMARC_PIO"  # the PlatformIO command to run, e.g. "python3 -m platformio"
BUILD_TIMEOUT_S = 900.0
INSTALL_HINT = (
    "install it with `pip install platformio` (https://docs.platformio.org/en/latest/core/installation/), "
    f"or set ${PIO_ENV_VAR} to its command"
)

Log = Callable[[str], None]


_LD = re.compile(r"(?:^|[/\\])ld(?:\.exe)?: ")


def last_error_line(output: str) -> str:
    """The line of a build's output that says what went wrong: the last compiler, linker or
    PlatformIO ``error`` line (not SCons' ``*** [target] Error 1`` or make's echo), and for
    ``collect2: error: ld returned 1`` the linker's own last message; else the last line."""
    lines = [ln.strip() for ln in output.splitlines() if ln.strip()]
    errors = [
        j
        for j, ln in enumerate(lines)
        if re.search(r"\berror\b", ln, re.I)
        and not ln.startswith("*** [")
        and not ln.startswith("=")
        and "[FAILED]" not in ln
        and not re.match(r"make(\[\d+\])?: \*\*\*", ln)
    ]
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


def find_platformio(
    env: str,
    project: Path = paths.REPO,
    environ: Mapping[str, str] | None = None,
    which: Callable[[str], str | None] | None = None,
    has_module: Callable[[str], bool] | None = None,
) -> list[str]:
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
        script = next(
            (p for p in (project / "tools" / "pio_offline.py", paths.REPO / "tools" / "pio_offline.py") if p.is_file()),
            None,
        )
        if script is None:
            raise PneumaError(
                f"--env {env} is one of this repository's offline twins, but tools/pio_offline.py is missing"
            )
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


def run_build(
    argv: list[str], log_path: Path, what: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> None:
    """Runs a build; PneumaError with its last error line when it fails. Output goes to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(log_path, "w", encoding="utf-8") as log:
            done = subprocess.run(
                argv, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, text=True, timeout=BUILD_TIMEOUT_S
            )
    except FileNotFoundError:
        raise PneumaError(f"{what}: {argv[0]} is not installed") from None
    except subprocess.TimeoutExpired:
        raise PneumaError(f"{what}: took over {BUILD_TIMEOUT_S:g} s (log: {log_path})") from None
    if done.returncode != 0:
        text = log_path.read_text(encoding="utf-8", errors="replace")
        raise PneumaError(f"{what} failed: {last_error_line(text)} (log: {log_path})")


def write_atomic(path: Path, data: bytes, mode: int | None = None) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    if mode is not None:
        os.chmod(tmp, mode)
    os.replace(tmp, path)


@contextlib.contextmanager
def locked(folder: Path) -> Iterator[None]:
    """One build at a time in ``folder`` (two ``host flash`` of two rigs share it)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as f:
        if sys.platform == "win32":
            yield
            return
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
