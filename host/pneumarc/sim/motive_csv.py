"""Motive's CSV export (format 1.23) of the virtual rig's rigid bodies, written as it streams.

The layout of a Motive 2.x export with quaternions in metres, Y up:

    Format Version,1.23,Take Name,...,Capture Frame Rate,100.000000,Export Frame Rate,100.000000,
        Capture Start Time,...,Total Frames in Take,N,Total Exported Frames,N,Rotation Type,Quaternion,
        Length Units,Meters,Coordinate Space,Global
    (blank)
    ,Type,Rigid Body,... (8 columns per body)
    ,Name,RB 1,...
    ,ID,1,...
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...
    0,0.000000,qx,qy,qz,qw,x,y,z,err,...

Quaternions come before positions and are scalar last; ``Time (Seconds)`` counts from the
first exported frame. The totals are unknown while streaming: they are written as ten-digit
placeholders and filled in by :meth:`MotiveCsvWriter.close`.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from pathlib import Path

from pneumarc.errors import PneumaError
from pneumarc.sim.plant import RIGID_BODY_NAMES, RigidBodyPose

FORMAT_VERSION = "1.23"
_TOTAL_WIDTH = 10
_COMPONENTS = ("Rotation",) * 4 + ("Position",) * 3 + ("Mean Marker Error",)


class MotiveCsvWriter:
    """Writes one row per mocap frame for the rigid bodies ``ids`` at ``frame_rate_hz``."""

    def __init__(self, path: str | Path, frame_rate_hz: float, ids: Sequence[int] = tuple(RIGID_BODY_NAMES),
                 take_name: str = "virtual_rig") -> None:
        self.path = Path(path)
        self.ids = tuple(ids)
        self.frames = 0
        self._t0: float | None = None
        try:
            self._f = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed by close()
        except OSError as e:
            raise PneumaError(f"cannot write the Motive CSV {self.path}: {e.strerror}") from e
        now = _dt.datetime.now()
        start = now.strftime("%Y-%m-%d %I.%M.%S.") + f"{now.microsecond // 1000:03d}" + now.strftime(" %p")
        placeholder = "0" * _TOTAL_WIDTH
        meta = [
            "Format Version", FORMAT_VERSION, "Take Name", take_name, "Take Notes", "",
            "Capture Frame Rate", f"{frame_rate_hz:.6f}", "Export Frame Rate", f"{frame_rate_hz:.6f}",
            "Capture Start Time", start, "Capture Start Frame", "0",
            "Total Frames in Take", placeholder, "Total Exported Frames", placeholder,
            "Rotation Type", "Quaternion", "Length Units", "Meters", "Coordinate Space", "Global",
        ]
        head = ",".join(meta)
        self._totals_at = [head.index(placeholder), head.rindex(placeholder)]
        per = len(_COMPONENTS)
        rows = [
            head,
            "",
            ",Type," + ",".join(["Rigid Body"] * per * len(self.ids)),
            ",Name," + ",".join(RIGID_BODY_NAMES.get(i, f"RB {i}") for i in self.ids for _ in range(per)),
            ",ID," + ",".join(str(i) for i in self.ids for _ in range(per)),
            ",," + ",".join(c for _ in self.ids for c in _COMPONENTS),
            "Frame,Time (Seconds)," + ",".join("X,Y,Z,W,X,Y,Z," for _ in self.ids),
        ]
        self._f.write("\n".join(rows) + "\n")

    def write(self, mocap_time_s: float, bodies: Sequence[RigidBodyPose]) -> None:
        """One frame: ``bodies`` in the order of ``ids``, at mocap time ``mocap_time_s``."""
        if self._t0 is None:
            self._t0 = mocap_time_s
        cells = [str(self.frames), f"{mocap_time_s - self._t0:.6f}"]
        for b in bodies:
            qx, qy, qz, qw = b.orientation
            x, y, z = b.position
            cells.append(f"{qx:.6f},{qy:.6f},{qz:.6f},{qw:.6f},{x:.6f},{y:.6f},{z:.6f},0.000000")
        self._f.write(",".join(cells) + "\n")
        self.frames += 1

    def close(self) -> None:
        """Fills in the frame totals and closes the file."""
        if self._f.closed:
            return
        self._f.close()
        total = str(self.frames).rjust(_TOTAL_WIDTH, "0").encode()
        with open(self.path, "r+b") as f:
            for at in self._totals_at:
                f.seek(at)
                f.write(total)
