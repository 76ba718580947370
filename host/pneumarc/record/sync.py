"""Putting mocap on the telemetry's tick grid: clock fits on host receive times (``shared/sync.md``).

Each source clock (the device's, the mocap system's) maps to the host's as ``host = a + b * src``
plus a latency that is never negative; :class:`EnvelopeFit` fits that line to the lower envelope
of the arrivals, and :class:`Aligner` maps a tick's instant through the host clock to the mocap clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

TELEMETRY_EMIT_DELAY_S = 0.010
"""Device time from a telemetry frame's ``time_us`` (its tick's start) to when its last byte has
left the board, when the info frame does not say better (see :func:`telemetry_emit_delay_s`)."""


def telemetry_emit_delay_s(acquisition_us: int, frame_bytes: int, baud: int = 115200) -> float:
    """When a tick's telemetry frame has left the board, after the tick's start: the firmware
    queues it when the acquisition round is done (the info frame's worst case ``acquisition_us``;
    the readout adds 0.25 ms on the AVR) and the UART sends ``frame_bytes`` (COBS and the
    delimiter included) at 10 bits a byte."""
    return acquisition_us / 1e6 + 250e-6 + frame_bytes * 10 / baud


TELEMETRY_SAMPLE_DELAY_S = 0.0
"""Device time from ``time_us`` to the tick's pressure samples: the acquisition round starts at
the tick's start (its conversions end 1.2-4.6 ms later; see shared/sync.md)."""
_RESET_BACK_S = 1.0  # a source clock that goes back further than this has restarted
_RATE_SPAN_S = 2.0  # a fit's own rate needs envelope points spanning this much source time
_BREAK_BUCKETS = 3  # this many newest buckets all off the line (by outlier_s) start a new fit
_Time = TypeVar("_Time", float, np.ndarray)  # one instant, or many


@dataclass(frozen=True)
class Line:
    """host = a + b * src (seconds)."""

    a: float
    b: float

    def to_host(self, src: _Time) -> _Time:
        return self.a + self.b * src

    def to_src(self, host: _Time) -> _Time:
        return (host - self.a) / self.b


class EnvelopeFit:
    """Online fit of ``host = a + b * src`` to the lower envelope of (src, host receive) pairs.

    ``bucket_s``: source time per bucket (one minimum each); ``window_s``: only the buckets of the
    last ``window_s`` of source time are fitted, so a slow change of rate is followed;
    ``outlier_s``: a bucket whose minimum lies more than this above the line is dropped from
    the refit.
    """

    def __init__(self, bucket_s: float = 0.1, window_s: float = 10.0, outlier_s: float = 0.002) -> None:
        self.bucket_s = bucket_s
        self.window_s = window_s
        self.outlier_s = outlier_s
        self.samples = 0
        self.restarts = 0
        self._prior_slope: float | None = None
        self._buckets: deque[list[float]] = deque()  # [bucket index, src at the min, min(host - src)]
        self._line: Line | None = None
        self._dirty = False

    def add(self, src_s: float, host_s: float) -> None:
        """One arrival: source-clock time of the event and host time it was received."""
        self.samples += 1
        k = math.floor(src_s / self.bucket_s)
        off = host_s - src_s
        buckets = self._buckets
        if buckets and buckets[-1][0] == k:
            if off < buckets[-1][2]:
                buckets[-1][1:] = [src_s, off]
                self._dirty = True
            return
        if buckets and k < buckets[-1][0]:
            if (buckets[-1][0] - k) * self.bucket_s > _RESET_BACK_S:  # the clock went back: a reset
                buckets.clear()
            else:  # a datagram overtaken by later ones: its own bucket, if still kept
                for b in buckets:
                    if b[0] == k and off < b[2]:
                        b[1:] = [src_s, off]
                        self._dirty = True
                return
        buckets.append([k, src_s, off])
        while buckets and (k - buckets[0][0]) * self.bucket_s > self.window_s:
            buckets.popleft()
        self._dirty = True

    @property
    def buckets(self) -> int:
        return len(self._buckets)

    @property
    def span_s(self) -> float:
        """Source time between the first and the newest bucket kept."""
        return self._buckets[-1][1] - self._buckets[0][1] if self._buckets else 0.0

    def line(self) -> Line | None:
        """The current fit, or None until three buckets spanning a bucket's length have arrived."""
        if not self._dirty:
            return self._line
        self._dirty = False
        self._line = self._fit(restart_allowed=True)
        return self._line

    def _fit(self, restart_allowed: bool) -> Line | None:
        if len(self._buckets) < 3:
            return None
        pts = np.array([(s, o) for _, s, o in self._buckets])
        src, off = pts[:, 0], pts[:, 1]
        if np.ptp(src) < self.bucket_s:
            return None
        s0 = float(src.mean())  # centred: mocap clocks read 1000s of seconds
        x = src - s0
        slope, icpt, resid, keep, base = _lower_fit(x, off, None, self.outlier_s)
        kept = np.flatnonzero(keep)
        if x[kept[-1]] - x[kept[0]] < _RATE_SPAN_S and self._prior_slope is not None:
            # Too short a stretch to tell the rate (a fit that just restarted): keep the rate of
            # the last long stretch.
            slope, icpt, resid, keep, base = _lower_fit(x, off, self._prior_slope, self.outlier_s, keep)
        elif x[kept[-1]] - x[kept[0]] >= _RATE_SPAN_S:
            self._prior_slope = slope
        if restart_allowed and _trailing(resid > self.outlier_s + base) >= _BREAK_BUCKETS:
            # A step up (a rig that stalled and took up its pace again): the newest buckets are all
            # late against the line, and what came before no longer describes the relation.
            run = _trailing(resid > self.outlier_s + base)
            for _ in range(len(self._buckets) - run):
                self._buckets.popleft()
            self.restarts += 1
            return self._fit(restart_allowed=False)
        lower = float(np.min(resid[keep]))  # the line under the envelope
        return Line(float(icpt + lower - slope * s0), float(1.0 + slope))


def _trailing(flags: np.ndarray) -> int:
    """How many of the last entries are all True."""
    false = np.flatnonzero(~flags)
    return len(flags) if false.size == 0 else len(flags) - 1 - int(false[-1])


def _lower_fit(
    x: np.ndarray, off: np.ndarray, slope_given: float | None, outlier_s: float, keep: np.ndarray | None = None
) -> tuple[float, float, np.ndarray, np.ndarray, float]:
    """A line through the lower envelope of (x, off): fit, drop what lies more than ``outlier_s``
    above, refit (up to three times). With ``slope_given`` only the offset is fitted."""
    keep = np.ones(len(x), dtype=bool) if keep is None else keep.copy()
    for _ in range(3):
        if slope_given is None:
            slope, icpt = np.polyfit(x[keep], off[keep], 1)
        else:
            slope, icpt = slope_given, float(np.median(off[keep] - slope_given * x[keep]))
        resid = off - (icpt + slope * x)
        # The envelope's points lie on or near the line; late buckets lie above it.
        base = max(0.0, float(np.min(resid[keep])))
        new = resid <= outlier_s + base
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    return float(slope), float(icpt), resid, keep, base


class Aligner:
    """Maps device-clock instants to the mocap clock through the host clock (two EnvelopeFits).

    Feed it every telemetry frame (:meth:`add_telemetry`) and every mocap frame
    (:meth:`add_mocap`); ask :meth:`mocap_time_of` for a tick's sample instant on the mocap clock.
    """

    def __init__(
        self,
        emit_delay_s: float = TELEMETRY_EMIT_DELAY_S,
        sample_delay_s: float = TELEMETRY_SAMPLE_DELAY_S,
        **fit_kwargs: float,
    ) -> None:
        self.emit_delay_s = emit_delay_s
        self.sample_delay_s = sample_delay_s
        self.device = EnvelopeFit(**fit_kwargs)
        self.mocap = EnvelopeFit(**fit_kwargs)

    def add_telemetry(self, device_s: float, host_rx_s: float) -> None:
        self.device.add(device_s + self.emit_delay_s, host_rx_s)

    def add_mocap(self, transmit_s: float, host_rx_s: float) -> None:
        self.mocap.add(transmit_s, host_rx_s)

    @property
    def ready(self) -> bool:
        return self.device.line() is not None and self.mocap.line() is not None

    @property
    def settled_s(self) -> float:
        """How much source time the shorter of the two fits spans (a fit's rate firms up with it)."""
        return min(self.device.span_s, self.mocap.span_s)

    def mocap_time_of(self, device_s: _Time) -> _Time | None:
        """The mocap-clock instant of the samples of the tick at ``device_s`` (its time_us), or None."""
        dev, moc = self.device.line(), self.mocap.line()
        if dev is None or moc is None:
            return None
        return moc.to_src(dev.to_host(device_s + self.sample_delay_s))

    def describe(self) -> dict[str, object]:
        """The fits, for the trial's metadata."""
        out: dict[str, object] = {
            "emit_delay_s": self.emit_delay_s,
            "sample_delay_s": self.sample_delay_s,
            "bucket_s": self.device.bucket_s,
            "window_s": self.device.window_s,
        }
        for name, fit in (("device", self.device), ("mocap", self.mocap)):
            line = fit.line()
            out[name] = (
                None
                if line is None
                else {
                    "host_minus_src_s": line.a,
                    "rate": line.b,
                    "samples": fit.samples,
                    "buckets": fit.buckets,
                    "restarts": fit.restarts,
                }
            )
        return out
