"""The native board in the rig's own process: ``build/sim/libboard_native.so`` through ctypes.

:class:`LibraryBoard` is :class:`pneumarc.sim.board.BoardProcess` with the pipes replaced by
one function call per step (``sim/native_board_library.h``).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from pneumarc.sim.board import BoardError, BoardProcess, _image_stamp

ABI = 2  # PNEUMARC_BOARD_LIB_ABI in sim/native_board_library.h
LIBRARY_SUFFIX = ".so"


def is_library(command: Sequence[str]) -> bool:
    """The board ``command`` is a shared library to load, not a program to run."""
    return len(command) == 1 and Path(command[0]).suffix == LIBRARY_SUFFIX


def _load(path: Path, private_copy: bool) -> ctypes.PyDLL:
    if not private_copy:
        return ctypes.PyDLL(str(path))
    fd, tmp = tempfile.mkstemp(prefix=".loading-", suffix=LIBRARY_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        shutil.copyfile(path, tmp)
        return ctypes.PyDLL(tmp)
    finally:
        os.unlink(tmp)


class LibraryBoard(BoardProcess):
    """:class:`BoardProcess` on a loaded ``libboard_native.so`` instead of a process.

    The step runs inside :meth:`start_step` (holding the GIL: it takes a few microseconds);
    :meth:`finish_step` then only reads its answer, so the rig's pipelined loop gives the same
    trajectory as with a process. ``cpu`` is ignored: there is no other process to keep close.

    The library (``sim/native_board_library.h``) is the board process's ``Board`` with the protocol's
    messages in memory: the rig hands it the same ``R``/``F``/``P`` bytes it would write to the
    process's stdin and gets back the same ``U``/``S``/``E`` bytes it would read from its stdout,
    so :class:`LibraryBoard` is :class:`pneumarc.sim.board.BoardProcess` with the pipes replaced
    by one function call per step. It saves what a process costs each step: two pipe writes, a
    poll, two reads and the switches to another process and back, which on this machine are
    about three times the firmware's own 6-7 us, and slow the twin's next step besides.

    A board from a :class:`pneumarc.sim.board.ReflashableCommand` is loaded from a private copy of
    its image, so that a replaced image is loaded anew at the next reset (the dynamic loader hands
    back the library it already has for a path it has loaded); the copy is made beside the image
    (``/tmp`` may be mounted ``noexec``) and deleted once mapped.

    A process that dies leaves a :class:`BoardError`; a board freed while a step runs would take
    the interpreter with it. :meth:`LibraryBoard.close` may therefore be called from any thread: a
    lock keeps it from freeing the board during a call.
    """

    def __init__(
        self,
        command: Sequence[str],
        log: Callable[[str], None] | None = None,
        cpu: int | None = None,
        eeprom_path: str | Path | None = None,
    ) -> None:
        self._lib: ctypes.PyDLL | None = None
        self._board: int | None = None
        self._lock = threading.Lock()  # a call into the board, or freeing it
        super().__init__(command, log=log, cpu=None, eeprom_path=eeprom_path)

    def _start(self) -> None:
        self._stamp = _image_stamp(self._images)
        self._buf = bytearray()
        self._pending = bytearray()
        self._out_ptr = ctypes.c_void_p()
        path = Path(self.command[0])
        try:
            lib = _load(path, private_copy=bool(self._images))
        except OSError as e:
            raise BoardError(f"cannot load {self.name}: {e}") from None
        try:
            abi = lib.pneumarc_board_abi
            new, free, run = lib.pneumarc_board_new, lib.pneumarc_board_free, lib.pneumarc_board_run
        except AttributeError as e:
            raise BoardError(f"{path} is not a native board library: {e}") from None
        abi.restype = ctypes.c_int
        if abi() != ABI:
            raise BoardError(
                f"{path} speaks board library ABI {abi()}, this host ABI {ABI}: rebuild it with `make -C sim native`"
            )
        new.argtypes = [ctypes.c_char_p]
        new.restype = ctypes.c_void_p
        free.argtypes = [ctypes.c_void_p]
        run.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(ctypes.c_void_p)]
        run.restype = ctypes.c_size_t
        # None: the library's default, board_native.eeprom beside the image it was loaded from (for
        # a private copy, the copy's folder); a caller that reflashes passes its own path.
        board = new(os.fsencode(self.eeprom_path) if self.eeprom_path is not None else None)
        if not board:
            raise BoardError(f"{self.name}: out of memory for a board")
        self._lib, self._board, self._free, self._run = lib, board, free, run
        self._out_ref = ctypes.byref(self._out_ptr)
        self._write(b"")  # collects the first S
        first = self._read_until_step()
        if first.sim_us != self.base_us:
            self.close()
            raise BoardError(f"{self.name} started at sim_us = {first.sim_us - self.base_us}; the protocol says 0")
        self.last = first

    def _write(self, data: bytes) -> None:
        with self._lock:
            board = self._board
            if board is not None:
                n = self._run(board, data, len(data), self._out_ref)
                if n:
                    self._buf += ctypes.string_at(self._out_ptr, n)
        if board is None:
            raise self._died("is closed")

    def _fill(self) -> None:
        raise self._died("answered without the S that ends a step")

    def _reap(self, timeout: float = 2.0) -> int | None:
        self.close()
        return None

    def _died(self, what: str) -> BoardError:
        self.close()
        return BoardError(f"{self.name} {what}")

    @property
    def running(self) -> bool:
        return self._board is not None

    def close(self) -> None:
        """Frees the board (the library stays mapped: ctypes cannot unload it safely)."""
        with self._lock:
            board, self._board = self._board, None
            if board is not None:
                self._free(board)


def open_board(
    command: Sequence[str],
    log: Callable[[str], None] | None = None,
    cpu: int | None = None,
    eeprom_path: str | Path | None = None,
) -> BoardProcess:
    """The board ``command`` names: a :class:`LibraryBoard` for a ``.so``, else a process; its
    EEPROM in ``eeprom_path`` (None: the board's default, see :class:`BoardProcess`)."""
    if is_library(command):
        return LibraryBoard(command, log=log, eeprom_path=eeprom_path)
    return BoardProcess(command, log=log, cpu=cpu, eeprom_path=eeprom_path)
