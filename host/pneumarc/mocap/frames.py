"""What every mocap source delivers: frames of rigid-body poses (:class:`MocapFrame`), and the
same as numpy arrays (:class:`MocapSeries`), in Motive's frame: metres, quaternions x, y, z, w.
:func:`select_bodies` picks rigid bodies by id or by name, with one error message for every source.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pneumarc.errors import PneumaError

NAN3 = (math.nan, math.nan, math.nan)
NAN4 = (math.nan, math.nan, math.nan, math.nan)

BodyKey = int | str
"""A rigid body named by its id (int) or by its name (str)."""


def _floats3(v: Sequence[float]) -> tuple[float, float, float]:
    x, y, z = v
    return float(x), float(y), float(z)


def _floats4(v: Sequence[float]) -> tuple[float, float, float, float]:
    x, y, z, w = v
    return float(x), float(y), float(z), float(w)


@dataclass(frozen=True)
class RigidBody:
    """One rigid body in one frame: Motive's frame, metres, quaternion x, y, z, w."""

    id: int
    name: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    tracked: bool


@dataclass(frozen=True)
class MocapFrame:
    """One mocap frame.

    Times, all in seconds:

    - ``host_rx_s``: ``time.monotonic()`` of this host when the datagram arrived (None for a
      frame read from a file);
    - ``timestamp_s``: the frame's timestamp on the mocap clock (NatNet ``timestamp``; the
      ``Time (Seconds)`` column of a Motive CSV);
    - ``exposure_s``, ``data_received_s``, ``transmit_s``: the server's high-resolution stamps of
      the cameras' mid-exposure, of the camera data reaching it and of sending (NatNet 3.0+),
      each divided by the clock frequency of its server info. Without them (an older bitstream,
      a file) ``exposure_s`` is ``timestamp_s`` and the other two are None;
    - ``precision_s``: NatNet 4.1's precision timestamp (seconds + fraction / 2^32), else None.

    ``bodies`` holds every selected rigid body by id, tracked or not.
    """

    frame_number: int
    timestamp_s: float
    exposure_s: float
    bodies: dict[int, RigidBody]
    host_rx_s: float | None = None
    data_received_s: float | None = None
    transmit_s: float | None = None
    precision_s: float | None = None
    models_changed: bool = False


def describe_bodies(available: Mapping[int, str]) -> str:
    """``1 (RB 1), 2 (RB 2), 3 (RB 3)``: the ids and names a source has, for error messages."""
    return ", ".join(f"{i} ({n})" for i, n in sorted(available.items())) or "no rigid bodies"


def select_bodies(available: Mapping[int, str], wanted: Iterable[BodyKey] | None, source: str) -> tuple[int, ...]:
    """The ids of ``wanted`` (ids or names; None: all of ``available``, by id), in that order.

    ``source`` starts the error message: ``"mocap stream has rigid bodies 1 (RB 1), 2 (RB 2);
    no rigid body named 'tip'"``. A name must match exactly one rigid body.
    """
    if wanted is None:
        return tuple(sorted(available))
    ids: list[int] = []
    for key in wanted:
        if isinstance(key, str):
            matches = [i for i, n in available.items() if n == key]
            if len(matches) != 1:
                what = (
                    f"no rigid body named {key!r}"
                    if not matches
                    else (f"{len(matches)} rigid bodies named {key!r}; select them by id")
                )
                raise PneumaError(f"{source} has rigid bodies {describe_bodies(available)}; {what}")
            rb_id = matches[0]
        elif isinstance(key, int | np.integer) and not isinstance(key, bool):
            rb_id = int(key)
            if rb_id not in available:
                raise PneumaError(
                    f"{source} has rigid bodies {describe_bodies(available)}; no rigid body with id {rb_id}"
                )
        else:
            raise PneumaError(f"select a rigid body by id (int) or by name (str), got {key!r}")
        if rb_id in ids:
            raise PneumaError(f"rigid body {rb_id} ({available[rb_id]}) is selected twice")
        ids.append(rb_id)
    return tuple(ids)


@dataclass(frozen=True)
class MocapSeries:
    """Frames of a fixed set of rigid bodies as arrays (N frames, B bodies).

    ``time_s`` is the time each frame stands for on the mocap clock (see :meth:`from_frames`);
    ``position_m`` (N, B, 3), ``orientation_xyzw`` (N, B, 4) and ``tracked`` (N, B) are indexed
    by frame, then by body in the order of ``ids``; :mod:`pneumarc.mocap.angle` and
    :mod:`pneumarc.mocap.resample` work on this form. Poses are as the source streams or exports
    them. A body that is not tracked in a frame has ``tracked = False``; its pose is NaN when the
    source gave none (an occluded CSV row, a body missing from a datagram) and otherwise what the
    source sent, which is not a measurement.
    """

    time_s: np.ndarray
    ids: tuple[int, ...]
    names: tuple[str, ...]
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    tracked: np.ndarray
    frame_number: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    host_rx_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        n, b = len(self.time_s), len(self.ids)
        if len(self.frame_number) == 0 and n:
            object.__setattr__(self, "frame_number", np.arange(n, dtype=np.int64))
        shapes = {"position_m": (n, b, 3), "orientation_xyzw": (n, b, 4), "tracked": (n, b), "frame_number": (n,)}
        if self.host_rx_s is not None:
            shapes["host_rx_s"] = (n,)
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise PneumaError(f"MocapSeries.{name}: expected shape {shape} ({n} frames, {b} bodies), got {got}")
        if len(self.names) != b:
            raise PneumaError(f"MocapSeries: expected {b} names (one per id), got {len(self.names)}")

    def __len__(self) -> int:
        return len(self.time_s)

    def index(self, body: BodyKey) -> int:
        """The column of ``body`` (an id or a name) in the per-body arrays."""
        ids = select_bodies(dict(zip(self.ids, self.names, strict=True)), [body], "mocap series")
        return self.ids.index(ids[0])

    def take(self, rows: np.ndarray | Sequence[int] | slice) -> MocapSeries:
        """The frames ``rows`` (a boolean mask, indices or a slice) as a new series."""
        return MocapSeries(
            self.time_s[rows],
            self.ids,
            self.names,
            self.position_m[rows],
            self.orientation_xyzw[rows],
            self.tracked[rows],
            self.frame_number[rows],
            None if self.host_rx_s is None else self.host_rx_s[rows],
        )

    @classmethod
    def from_frames(
        cls, frames: Sequence[MocapFrame], ids: Sequence[int] | None = None, time: str = "exposure_s"
    ) -> MocapSeries:
        """Stacks ``frames``; ``ids`` (default: the first frame's) must be in every frame.

        ``time`` picks the frame time that becomes ``time_s``: ``"exposure_s"`` (default),
        ``"timestamp_s"`` or ``"precision_s"``.
        """
        if time not in ("exposure_s", "timestamp_s", "precision_s"):
            raise PneumaError(f"time must be exposure_s, timestamp_s or precision_s, got {time!r}")
        if ids is None:
            ids = tuple(frames[0].bodies) if frames else ()
        ids = tuple(ids)
        n, b = len(frames), len(ids)
        names = [""] * b
        pos = np.full((n, b, 3), np.nan)
        quat = np.full((n, b, 4), np.nan)
        tracked = np.zeros((n, b), bool)
        times = np.empty(n)
        numbers = np.empty(n, np.int64)
        rx = np.full(n, np.nan)
        for k, f in enumerate(frames):
            t = getattr(f, time)
            times[k] = math.nan if t is None else t
            numbers[k] = f.frame_number
            rx[k] = math.nan if f.host_rx_s is None else f.host_rx_s
            for j, rb_id in enumerate(ids):
                body = f.bodies.get(rb_id)
                if body is None:
                    raise PneumaError(
                        f"frame {f.frame_number} has no rigid body {rb_id}: it has "
                        f"{describe_bodies({i: r.name for i, r in f.bodies.items()})}"
                    )
                names[j] = names[j] or body.name
                pos[k, j] = body.position
                quat[k, j] = body.orientation
                tracked[k, j] = body.tracked
        has_rx = any(f.host_rx_s is not None for f in frames)
        return cls(times, ids, tuple(names), pos, quat, tracked, numbers, rx if has_rx else None)

    def frames(self) -> list[MocapFrame]:
        """The series as :class:`MocapFrame` objects (``timestamp_s`` = ``exposure_s`` = ``time_s``)."""
        out = []
        for k in range(len(self)):
            bodies = {
                rb_id: RigidBody(
                    rb_id,
                    self.names[j],
                    _floats3(self.position_m[k, j]),
                    _floats4(self.orientation_xyzw[k, j]),
                    bool(self.tracked[k, j]),
                )
                for j, rb_id in enumerate(self.ids)
            }
            rx = None if self.host_rx_s is None or math.isnan(self.host_rx_s[k]) else float(self.host_rx_s[k])
            t = float(self.time_s[k])
            out.append(MocapFrame(int(self.frame_number[k]), t, t, bodies, host_rx_s=rx))
        return out
