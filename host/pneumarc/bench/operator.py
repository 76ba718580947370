"""The operator's part of a bench check: a question at the prompt (``input()``, or a callback that
a test or a notebook gives) answered while the board is kept alive (:func:`ask_while_alive`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from pneumarc.device import Device
from pneumarc.errors import PneumaError

Ask = Callable[[str], str]
"""Shows a prompt, returns the operator's line (``input`` by default)."""


def ask_while_alive(device: Device, ask: Ask | None, prompt: str) -> str:
    """``ask(prompt)`` (None: ``input``, looked up now) in a thread while this one drains the
    board's frames and pings it, so its watchdog never trips and no telemetry piles up however
    long the operator takes; PneumaError when the input ends (EOF), or what ``ask`` raised."""
    answer_with = input if ask is None else ask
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
        latest = None
        for _, frame in device.poll(0.05):
            if frame.type == "telemetry":
                latest = frame.time_us
        device.keep_alive(device_time_us=latest)
    if failed:
        if isinstance(failed[0], EOFError):
            raise PneumaError(f"no answer at the prompt (end of input): {prompt.strip()}") from None
        raise failed[0]
    return answer[0]
