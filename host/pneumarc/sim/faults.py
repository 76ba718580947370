"""Fault injection on the virtual rig's serial link: dropped and corrupted bytes.

Per-byte rates and scheduled faults for each direction: :class:`LinkFaults`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pneumarc.errors import PneumaError

Direction = Literal["h2d", "d2h"]
DIRECTIONS: tuple[str, ...] = ("h2d", "d2h")


def check_direction(direction: str) -> Direction:
    if direction not in DIRECTIONS:
        raise PneumaError(f"unknown link direction {direction!r}: expected h2d (host to device) or d2h")
    return direction  # type: ignore[return-value]


def check_rate(rate: float, what: str) -> float:
    rate = float(rate)
    if not 0.0 <= rate <= 1.0:
        raise PneumaError(f"{what} must be a probability per byte in 0..1, got {rate}")
    return rate


@dataclass
class LinkFaultRates:
    """Per-byte probabilities of dropping or corrupting a byte, per direction."""

    drop_h2d: float = 0.0
    drop_d2h: float = 0.0
    corrupt_h2d: float = 0.0
    corrupt_d2h: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop_h2d", "drop_d2h", "corrupt_h2d", "corrupt_d2h"):
            setattr(self, name, check_rate(getattr(self, name), name))


class LinkFaults:
    """Applies :class:`LinkFaultRates` and scheduled byte faults to the bytes of each direction.

    Each direction (``h2d``: host to device, ``d2h``: device to host) has a per-byte drop rate and
    a per-byte corruption rate, drawn from the injected generator, and a count of bytes still to
    drop or corrupt from a scheduled fault ("drop the next 3 bytes from t = 2.0 s"). A corrupted
    byte is XORed with a random non-zero value, so it may become a frame delimiter, as noise on a
    real line can make one.
    """

    def __init__(self, rates: LinkFaultRates | None = None, rng: np.random.Generator | None = None) -> None:
        self.rates = rates or LinkFaultRates()
        self.rng = rng if rng is not None else np.random.default_rng()
        self.skip_next = {"h2d": 0, "d2h": 0}
        self.drop_next = {"h2d": 0, "d2h": 0}
        self.corrupt_next = {"h2d": 0, "d2h": 0}
        self.dropped = {"h2d": 0, "d2h": 0}
        self.corrupted = {"h2d": 0, "d2h": 0}

    def schedule(self, direction: Direction, drop: int = 0, corrupt: int = 0, skip: int = 0) -> None:
        """In ``direction``: lets ``skip`` bytes pass, drops the next ``drop`` and corrupts the
        ``corrupt`` after them."""
        self.skip_next[direction] = int(skip)
        self.drop_next[direction] += int(drop)
        self.corrupt_next[direction] += int(corrupt)

    def apply(self, data: bytes, direction: Direction) -> bytes:
        """``data`` as it arrives at the other end."""
        rates = self.rates
        if direction == "d2h":
            drop_rate, corrupt_rate = rates.drop_d2h, rates.corrupt_d2h
        else:
            drop_rate, corrupt_rate = rates.drop_h2d, rates.corrupt_h2d
        if not data or (
            not drop_rate and not corrupt_rate and not self.drop_next[direction] and not self.corrupt_next[direction]
        ):
            return data
        out = bytearray(data)
        keep = np.ones(len(out), dtype=bool)
        i = min(len(out), self.skip_next[direction])
        self.skip_next[direction] -= i
        while i < len(out) and self.drop_next[direction] and not self.skip_next[direction]:
            keep[i] = False
            self.drop_next[direction] -= 1
            i += 1
        while i < len(out) and self.corrupt_next[direction] and not self.skip_next[direction]:
            out[i] ^= int(self.rng.integers(1, 256))
            self.corrupted[direction] += 1
            self.corrupt_next[direction] -= 1
            i += 1
        if drop_rate:
            keep &= self.rng.random(len(out)) >= drop_rate
        if corrupt_rate:
            hits = np.flatnonzero((self.rng.random(len(out)) < corrupt_rate) & keep)
            for j, mask in zip(hits.tolist(), self.rng.integers(1, 256, size=len(hits)).tolist(), strict=True):
                out[j] ^= mask
            self.corrupted[direction] += len(hits)
        if keep.all():
            return bytes(out)
        self.dropped[direction] += int((~keep).sum())
        return bytes(np.frombuffer(bytes(out), dtype=np.uint8)[keep].tobytes())
