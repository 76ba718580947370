"""The virtual rigs ``host sim`` is serving on this machine, so that ``host flash`` can flash them.

A virtual board's flash is a file: each ``host sim`` runs a private copy of its image
(:func:`prepare`) and registers its port (:func:`register`); ``host flash`` finds the entry
(:func:`find`) and replaces the copy, which the board runs from its next reset.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.sim.board import ReflashableCommand

RIGS_DIR = paths.build_dir() / "sim" / "rigs"
LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class RigEntry:
    """One running ``host sim``: its serial URL, process, backend and the image files it runs."""

    url: str
    pid: int
    backend: str
    command: tuple[str, ...]
    images: tuple[Path, ...]

    def to_dict(self) -> dict:
        return {
            "url": self.url,
            "pid": self.pid,
            "backend": self.backend,
            "command": list(self.command),
            "images": [str(p) for p in self.images],
        }

    @classmethod
    def from_dict(cls, d: dict) -> RigEntry:
        return cls(
            str(d["url"]), int(d["pid"]), str(d["backend"]), tuple(d["command"]), tuple(Path(p) for p in d["images"])
        )


def socket_port(url: str) -> int | None:
    """The TCP port of a ``socket://`` URL on this machine (the virtual rig's), else None."""
    if not url.startswith("socket://"):
        return None
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        return None
    if port is None or (parts.hostname or "") not in LOOPBACK:
        return None
    return port


def _alive(pid: int) -> bool:
    if os.name == "nt":  # os.kill(pid, 0) would send CTRL_C_EVENT there: take every entry as live
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def slot_dir(pid: int | None = None, rigs_dir: Path = RIGS_DIR) -> Path:
    return rigs_dir / f"pid-{os.getpid() if pid is None else pid}"


def prepare(backend: str, command: Sequence[str], rigs_dir: Path = RIGS_DIR) -> ReflashableCommand:
    """Copies the image of the board ``command`` (from :func:`pneumarc.sim.board.board_command`)
    into this process's folder and returns the command that runs the copy.

    The folder is ``build/sim/rigs/pid-PID/`` (the native board's library ``libboard_native.so``,
    or for the avr backend the Mega image ``firmware.elf`` that ``build/sim/board_avr`` loads); the
    copy runs through a :class:`pneumarc.sim.board.ReflashableCommand`, so ``host flash`` changes
    nothing outside it: ``build/sim/libboard_native.so`` and the checked-in header stay as they are."""
    prune(rigs_dir)
    folder = slot_dir(rigs_dir=rigs_dir)
    shutil.rmtree(folder, ignore_errors=True)  # a folder left by an earlier process of this pid
    folder.mkdir(parents=True)
    command = [str(c) for c in command]
    source = Path(command[0] if backend == "native" else command[1])
    image = folder / (source.name if backend == "native" else "firmware.elf")
    try:
        shutil.copy2(source, image)
    except OSError as e:
        raise PneumaError(f"cannot copy the board's image {source} to {image}: {e.strerror}") from None
    if backend == "native":
        return ReflashableCommand([str(image), *command[1:]], [image])
    return ReflashableCommand([command[0], str(image), *command[2:]], [image])


def default_eeprom(backend: str, command: Sequence[str]) -> Path:
    """The EEPROM file of ``host sim``'s board: beside the image ``command`` (from
    :func:`pneumarc.sim.board.board_command`) names, not beside this process's copy of it (removed
    when it stops), so the record survives a restart: ``build/sim/board_native.eeprom`` for the
    native board, ``FIRMWARE.elf.eeprom`` for the Mega image (``sim/PROTOCOL.md``)."""
    if backend == "native":
        return Path(command[0]).parent / "board_native.eeprom"
    elf = Path(command[1])
    return elf.with_name(elf.name + ".eeprom")


def register(url: str, backend: str, command: ReflashableCommand, rigs_dir: Path = RIGS_DIR) -> Path:
    """Writes the entry of the rig serving ``url`` (atomically), ``build/sim/rigs/PORT.json``, once
    its serial port is bound; returns its path. :func:`release` removes it, with the folder."""
    port = socket_port(url)
    if port is None:
        raise PneumaError(f"{url}: not a socket:// URL on this machine")
    entry = RigEntry(url, os.getpid(), backend, tuple(command), command.images)
    path = rigs_dir / f"{port}.json"
    rigs_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(entry.to_dict(), indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def release(url: str | None, rigs_dir: Path = RIGS_DIR) -> None:
    """Removes this process's entry (for ``url``) and its image folder."""
    port = socket_port(url) if url else None
    if port is not None:
        path = rigs_dir / f"{port}.json"
        try:
            if RigEntry.from_dict(json.loads(path.read_text(encoding="utf-8"))).pid == os.getpid():
                path.unlink()
        except (OSError, ValueError, KeyError, TypeError):
            pass
    shutil.rmtree(slot_dir(rigs_dir=rigs_dir), ignore_errors=True)


def prune(rigs_dir: Path = RIGS_DIR) -> None:
    """Removes the entries and folders of rigs whose process is gone (a ``host sim`` killed hard)."""
    if not rigs_dir.is_dir():
        return
    for path in rigs_dir.glob("*.json"):
        try:
            pid = RigEntry.from_dict(json.loads(path.read_text(encoding="utf-8"))).pid
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not _alive(pid):
            path.unlink(missing_ok=True)
    for folder in rigs_dir.glob("pid-*"):
        try:
            pid = int(folder.name[4:])
        except ValueError:
            continue
        if pid != os.getpid() and not _alive(pid):
            shutil.rmtree(folder, ignore_errors=True)


def find(url: str, rigs_dir: Path = RIGS_DIR) -> RigEntry:
    """The running rig that serves ``url``. PneumaError, saying why, when there is none.

    ``host flash --port socket://127.0.0.1:PORT`` builds an image with the new header and replaces
    the entry's copy with it; the connection it then opens resets the board, as DTR does, and the
    board starts again from the new image."""
    port = socket_port(url)
    if port is None:
        raise PneumaError(
            f"{url}: not a virtual rig's port (socket://127.0.0.1:PORT, the first line `host sim` prints)"
        )
    path = rigs_dir / f"{port}.json"
    try:
        entry = RigEntry.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError:
        raise PneumaError(
            f"{url}: no virtual rig of this checkout serves that port ({path} is missing): "
            "start one with `host sim`, which prints its port"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise PneumaError(f"{path}: unreadable rig entry ({e})") from None
    if not _alive(entry.pid):
        raise PneumaError(f"{url}: the virtual rig that served it (host sim, pid {entry.pid}) is gone")
    return entry
