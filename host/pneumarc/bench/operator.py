"""The operator's part of a bench check: a question at the prompt answered while the board is kept
alive (:func:`ask_while_alive`). The line comes from stdin's file descriptor, read in this thread
between polls of the board, or from a callback that a test or a notebook gives.
"""

from __future__ import annotations

import os
import select
import sys
import threading
from collections.abc import Callable
from typing import TextIO

from pneumarc.device import Device
from pneumarc.errors import PneumaError

Ask = Callable[[str], str]
"""Shows a prompt, returns the operator's line."""

scripted: Ask | None = None
"""The operator of every prompt asked without a callback, when set (tests that run ``host``'s main)."""

POLL_S = 0.05
READ_BYTES = 4096


class _Stdin:
    """What was read from stdin's descriptor and not yet answered: a prompt takes one line, the
    next prompt the next (the operator may type ahead, a script may pipe every answer at once)."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.ended = False

    def line(self) -> str | None:
        cut = self.buffer.find(b"\n")
        if cut < 0:
            if not self.ended or not self.buffer:
                return None
            cut = len(self.buffer)  # a last line without its newline
        text = bytes(self.buffer[:cut]).decode("utf-8", errors="replace").removesuffix("\r")
        del self.buffer[: cut + 1]
        return text

    def read(self, fd: int) -> None:
        try:
            chunk = os.read(fd, READ_BYTES)
        except OSError as e:  # a terminal hung up
            raise PneumaError(f"stdin: {e.strerror or e}") from e
        if chunk:
            self.buffer += chunk
        else:
            self.ended = True


_stdin = _Stdin()


def _drain(device: Device) -> None:
    """The board's frames of one poll, discarded, and a ping when one is due."""
    latest = None
    for _, frame in device.poll(POLL_S):
        if frame.type == "telemetry":
            latest = frame.time_us
    device.keep_alive(device_time_us=latest)


def _end_of_input(prompt: str) -> PneumaError:
    return PneumaError(f"no answer at the prompt (end of input): {prompt.strip()}")


def _stdin_fd() -> int | None:
    """stdin's descriptor when select() can wait on it (not a notebook's or a test's stand-in)."""
    try:
        fd = sys.stdin.fileno()
        select.select([fd], [], [], 0)
    except (AttributeError, ValueError, OSError):  # io.UnsupportedOperation is an OSError and a ValueError
        return None
    return fd


def ask_while_alive(device: Device, ask: Ask | None, prompt: str, *, prompt_to: TextIO | None = None) -> str:
    """The operator's answer to ``prompt`` while this thread drains the board's frames and pings
    it, so its watchdog never trips and no telemetry piles up however long the operator takes.

    ``ask`` None (and no :data:`scripted` operator): ``prompt`` on ``prompt_to`` (default stdout,
    as ``input`` has it), the line from stdin's descriptor with ``os.read``, never through the
    buffered ``sys.stdin``, so Ctrl-C or an error here leaves no thread blocked in it (the
    interpreter aborts at exit when one holds stdin's lock). A callback runs in a thread, the board
    kept alive here. PneumaError when the input ends, or what ``ask`` raised."""
    answer_with = ask if ask is not None else scripted
    if answer_with is not None:
        return _ask_in_thread(device, answer_with, prompt)
    stream = prompt_to if prompt_to is not None else sys.stdout
    stream.write(prompt)
    stream.flush()
    fd = _stdin_fd()
    if fd is None:
        return _ask_in_thread(device, lambda _prompt: _read_stdin_object(prompt), prompt)
    while (line := _stdin.line()) is None:
        if _stdin.ended:
            raise _end_of_input(prompt)
        ready, _, _ = select.select([fd], [], [], 0)
        if ready:
            _stdin.read(fd)
            continue
        _drain(device)
    return line


def _read_stdin_object(prompt: str) -> str:
    """A line from ``sys.stdin`` when it has no descriptor (a notebook's, a StringIO)."""
    line = sys.stdin.readline()
    if not line:
        raise _end_of_input(prompt)
    return line.removesuffix("\n").removesuffix("\r")


def _ask_in_thread(device: Device, answer_with: Ask, prompt: str) -> str:
    answer: list[str] = []
    failed: list[BaseException] = []

    def run() -> None:
        try:
            answer.append(answer_with(prompt))
        except BaseException as e:  # re-raised below, in the caller's thread
            failed.append(e)

    thread = threading.Thread(target=run, name="bench-operator", daemon=True)
    thread.start()
    while thread.is_alive():
        _drain(device)
    if failed:
        if isinstance(failed[0], EOFError):
            raise _end_of_input(prompt) from None
        raise failed[0]
    return answer[0]
