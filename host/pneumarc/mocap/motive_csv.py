"""Motive's CSV export of rigid bodies (format 1.2x): :func:`read_motive_csv` reads one into a
:class:`MocapSeries`; :class:`MotiveCsvWriter` writes one as a stream goes (the virtual rig's
``host sim --motive-csv``). Both follow the one layout defined below.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.mocap.frames import BodyKey, MocapFrame, MocapSeries, select_bodies

# The layout (OptiTrack, "Data Export: CSV"; every row starts with two cells for the frame and
# the time), seven header rows then one row per frame:
#
#     Format Version,1.23,Take Name,...,Capture Frame Rate,100.000000,...,Rotation Type,Quaternion,
#         Length Units,Meters,...                                       (key, value pairs)
#     (blank)
#     ,Type,Rigid Body,Rigid Body,...,Marker,...
#     ,Name,RB 1,RB 1,...
#     ,ID,1,1,...
#     ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
#     Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...
#     0,0.000000,qx,qy,qz,qw,x,y,z,err,...
#
# Quaternions are x, y, z, w (scalar last) and come before positions. Motive writes a rigid
# body's streaming id (an integer) in the ID row, some 2.x releases its hexadecimal asset id.
FORMAT_VERSION = "1.23"  # what the writer writes; the reader takes any 1.2x
HEADER_ROWS = 7  # metadata, blank, Type, Name, ID, component, axis
LABELS = ("Type", "Name", "ID")  # column B of rows 3-5
FRAME_COLUMNS = ("Frame", "Time (Seconds)")  # columns A and B of the axis row
RIGID_BODY = "Rigid Body"  # a rigid body's cells in the Type row
ROTATION, POSITION, MARKER_ERROR = "Rotation", "Position", "Mean Marker Error"
QUAT_AXES = ("X", "Y", "Z", "W")
POS_AXES = ("X", "Y", "Z")
POSE_COLUMNS = tuple((ROTATION, a) for a in QUAT_AXES) + tuple((POSITION, a) for a in POS_AXES)
"""A rigid body's seven pose columns as (component, axis): qx, qy, qz, qw, x, y, z."""
BODY_COLUMNS = (*POSE_COLUMNS, (MARKER_ERROR, ""))
"""The columns the writer gives each rigid body, in order: the pose, then the mean marker error."""
LENGTH_UNITS_M = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}


@dataclass(frozen=True)
class MotiveTake:
    """A Motive CSV export: its metadata row and its rigid bodies (``series``, in metres).

    ``series.time_s`` is the ``Time (Seconds)`` column and ``series.frame_number`` the
    ``Frame`` column.
    """

    source: str
    info: dict[str, str]
    length_scale_m: float
    series: MocapSeries

    def frames(self) -> list[MocapFrame]:
        """One :class:`MocapFrame` per row (``host_rx_s`` None; ``exposure_s`` = the time column)."""
        return self.series.frames()


def _col(c: int) -> str:
    """Spreadsheet column name of 0-based column ``c``: 0 -> A, 26 -> AA."""
    name = ""
    c += 1
    while c:
        c, r = divmod(c - 1, 26)
        name = chr(65 + r) + name
    return name


def _where(source: str, row: int, col: int | None = None) -> str:
    return f"{source}: row {row}" + ("" if col is None else f", column {_col(col)}")


def _parse_id(text: str, source: str, col: int) -> int:
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return int(text, 16)
    except ValueError:
        raise PneumaError(
            f"{_where(source, 5, col)}: rigid body ID {text!r} is neither an integer nor a hexadecimal asset id"
        ) from None


def _read_info(row: list[str], source: str) -> dict[str, str]:
    if row:
        row = [row[0].lstrip("\ufeff"), *row[1:]]
    if not row or row[0].strip() != "Format Version":
        raise PneumaError(
            f"{_where(source, 1)}: expected Motive's CSV header starting 'Format Version', got "
            f"{','.join(row[:2])!r} (export with the header on)"
        )
    return {row[i].strip(): row[i + 1].strip() if i + 1 < len(row) else "" for i in range(0, len(row), 2)}


def _body_columns(rows: list[list[str]], source: str) -> dict[int, tuple[str, list[int]]]:
    """id -> (name, the 7 columns qx, qy, qz, qw, x, y, z) of every rigid body in the header."""
    types, names, ids, comps, axes = rows[2:7]
    if tuple(r[1].strip() if len(r) > 1 else "" for r in (types, names, ids)) != LABELS:
        raise PneumaError(f"{_where(source, 3)}: expected the Type, Name and ID rows in rows 3-5 (column B)")
    if len(axes) < 2 or axes[0].strip() != FRAME_COLUMNS[0] or not axes[1].strip().startswith("Time"):
        raise PneumaError(f"{_where(source, 7)}: expected the header row 'Frame,Time (Seconds),...'")
    found: dict[int, tuple[str, dict[tuple[str, str], int]]] = {}

    def cell(r: list[str], c: int) -> str:
        return r[c].strip() if c < len(r) else ""

    for c in range(2, len(axes)):
        if cell(types, c) != RIGID_BODY:
            continue
        comp, axis = cell(comps, c), cell(axes, c)
        if comp not in (ROTATION, POSITION):
            continue  # Mean Marker Error, Marker Quality
        rb_id = _parse_id(cell(ids, c), source, c)
        name = cell(names, c)
        have_name, cols = found.setdefault(rb_id, (name, {}))
        if have_name != name:
            raise PneumaError(f"{_where(source, 4, c)}: rigid body {rb_id} is named {have_name!r} and {name!r}")
        if (comp, axis) in cols:
            raise PneumaError(f"{_where(source, 7, c)}: rigid body {rb_id} ({name}) has two {comp} {axis} columns")
        cols[(comp, axis)] = c
    out = {}
    for rb_id, (name, cols) in found.items():
        missing = [f"{c} {a}" for c, a in POSE_COLUMNS if (c, a) not in cols]
        if missing:
            raise PneumaError(
                f"{source}: rigid body {rb_id} ({name}) has no {', '.join(missing)} column "
                "(export with Rotation Type Quaternion)"
            )
        out[rb_id] = (name, [cols[k] for k in POSE_COLUMNS])
    return out


def _number(text: str, source: str, row: int, col: int, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise PneumaError(f"{_where(source, row, col)} ({what}): {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise PneumaError(f"{_where(source, row, col)} ({what}): {text.strip()!r} is not a finite number")
    return value


def read_motive_csv(source: str | Path | TextIO, bodies: Sequence[BodyKey] | None = None) -> MotiveTake:
    """Reads a Motive CSV export (a path, or an open text stream); ``bodies`` selects rigid
    bodies by id or by name (None: all, by id). Every error is a one-line PneumaError naming
    the row and column (as a spreadsheet shows them); a file that is not UTF-8 text names the
    first byte that is not.

    Each rigid body's columns are found by their Type, Name, ID, component and axis cells, not
    by position; columns of any other type (markers, rigid-body markers, bones) and the mean
    marker error are skipped. Positions are converted from the file's ``Length Units`` to
    metres. An occluded frame has empty cells: the body is untracked there, with a NaN pose (so
    is a body with some of its seven cells empty, or a row cut short). A hexadecimal asset id in
    the ID row is read as a hexadecimal integer; such a body is easier selected by name."""
    if isinstance(source, str | Path):
        path = Path(source)
        try:
            with open(path, newline="", encoding="utf-8-sig") as f:
                return _read(f, str(path), bodies)
        except OSError as e:
            raise PneumaError(f"cannot read the Motive CSV {path}: {e.strerror}") from e
        except UnicodeDecodeError:
            raise PneumaError(_not_utf8(path)) from None
    name = getattr(source, "name", "Motive CSV")
    try:
        return _read(source, name, bodies)
    except UnicodeDecodeError as e:
        raise PneumaError(
            f"cannot read the Motive CSV {name}: it is not UTF-8 text ({e.reason} at byte "
            f"{e.start} of a block); export the take from Motive as CSV"
        ) from None


_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


def _not_utf8(path: Path) -> str:
    """Where a file stops being UTF-8, as a one-line message (its bytes are read again to say so)."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        return f"cannot read the Motive CSV {path}: {e.strerror}"
    head = f"cannot read the Motive CSV {path}: it is not UTF-8 text"
    if raw.startswith(_UTF16_BOMS):
        return f'{head} but UTF-16 (a spreadsheet\'s "Unicode text"); export the take from Motive as CSV'
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        return (
            f"{head}: byte 0x{raw[e.start]:02x} at offset {e.start} (line {line}) is not UTF-8; "
            "export the take from Motive as CSV"
        )
    return f"{head}; export the take from Motive as CSV"  # changed between the two reads


def _read(f: Iterable[str], name: str, bodies: Sequence[BodyKey] | None) -> MotiveTake:
    reader = csv.reader(f)
    try:
        return _read_rows(reader, name, bodies)
    except csv.Error as e:  # a NUL byte, an unterminated quote: binary data, not an export
        raise PneumaError(
            f"{name}: line {reader.line_num}: not a CSV file ({e}); export the take from Motive as CSV"
        ) from None


def _read_rows(reader: Iterator[list[str]], name: str, bodies: Sequence[BodyKey] | None) -> MotiveTake:
    rows = []
    for row in reader:
        rows.append(row)
        if len(rows) == HEADER_ROWS:
            break
    if len(rows) < HEADER_ROWS:
        raise PneumaError(f"{name}: {len(rows)} rows, expected Motive's {HEADER_ROWS} header rows")
    info = _read_info(rows[0], name)
    rotation = info.get("Rotation Type", "")
    if rotation != "Quaternion":
        raise PneumaError(f"{name}: Rotation Type is {rotation or 'not given'}; export with Rotation Type Quaternion")
    units = info.get("Length Units", "")
    scale = LENGTH_UNITS_M.get(units.lower())
    if scale is None:
        raise PneumaError(f"{name}: Length Units {units or 'not given'}: expected Meters, Centimeters or Millimeters")
    columns = _body_columns(rows, name)
    ids = select_bodies({i: n for i, (n, _) in columns.items()}, bodies, name)
    picked = [columns[i][1] for i in ids]
    labels = [[f"{columns[i][0]} {c} {a}" for c, a in POSE_COLUMNS] for i in ids]
    numbers, times, poses, tracked = [], [], [], []
    for r, row in enumerate(reader, start=HEADER_ROWS + 1):
        if not any(cell.strip() for cell in row):
            continue
        numbers.append(int(_number(row[0], name, r, 0, "Frame")))
        times.append(_number(row[1] if len(row) > 1 else "", name, r, 1, "Time"))
        pose_row, tracked_row = [], []
        for cols, label in zip(picked, labels, strict=True):
            cells = [row[c].strip() if c < len(row) else "" for c in cols]
            values = [_number(t, name, r, c, w) if t else math.nan for t, c, w in zip(cells, cols, label, strict=True)]
            seen = all(cells)
            pose_row.append(values if seen else [math.nan] * 7)
            tracked_row.append(seen)
        poses.append(pose_row)
        tracked.append(tracked_row)
    pose = np.asarray(poses, float).reshape(len(times), len(ids), 7)
    series = MocapSeries(
        time_s=np.asarray(times, float),
        ids=ids,
        names=tuple(columns[i][0] for i in ids),
        position_m=pose[:, :, 4:7] * scale,
        orientation_xyzw=pose[:, :, 0:4],
        tracked=np.asarray(tracked, bool).reshape(len(times), len(ids)),
        frame_number=np.asarray(numbers, np.int64),
    )
    return MotiveTake(name, info, scale, series)


class PoseLike(Protocol):
    """A rigid body's pose as the writer takes it: Motive's frame, metres, quaternion x, y, z, w."""

    @property
    def position(self) -> tuple[float, float, float]: ...

    @property
    def orientation(self) -> tuple[float, float, float, float]: ...


_TOTAL_WIDTH = 10  # the frame totals' placeholders: unknown while streaming, filled in by close()


class MotiveCsvWriter:
    """Writes a Motive CSV export as frames come: one row per frame for the rigid bodies ``bodies``
    (id -> name, in column order) at ``frame_rate_hz``, in metres with quaternions; ``Time
    (Seconds)`` counts from the first frame written. The frame totals in the metadata row are
    ten-digit placeholders until :meth:`close` fills them in."""

    def __init__(
        self, path: str | Path, frame_rate_hz: float, bodies: Mapping[int, str], take_name: str = "virtual_rig"
    ) -> None:
        self.path = Path(path)
        self.ids = tuple(bodies)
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
            "Format Version",
            FORMAT_VERSION,
            "Take Name",
            take_name,
            "Take Notes",
            "",
            "Capture Frame Rate",
            f"{frame_rate_hz:.6f}",
            "Export Frame Rate",
            f"{frame_rate_hz:.6f}",
            "Capture Start Time",
            start,
            "Capture Start Frame",
            "0",
            "Total Frames in Take",
            placeholder,
            "Total Exported Frames",
            placeholder,
            "Rotation Type",
            "Quaternion",
            "Length Units",
            "Meters",
            "Coordinate Space",
            "Global",
        ]
        head = ",".join(meta)
        self._totals_at = [head.index(placeholder), head.rindex(placeholder)]
        per = len(BODY_COLUMNS)
        type_row, name_row, id_row = (
            [RIGID_BODY] * per * len(self.ids),
            [bodies[i] for i in self.ids for _ in range(per)],
            [str(i) for i in self.ids for _ in range(per)],
        )
        rows = [
            head,
            "",
            *(",".join(["", label, *cells]) for label, cells in zip(LABELS, (type_row, name_row, id_row), strict=True)),
            ",".join(["", "", *(c for _ in self.ids for c, _ in BODY_COLUMNS)]),
            ",".join([*FRAME_COLUMNS, *(a for _ in self.ids for _, a in BODY_COLUMNS)]),
        ]
        self._f.write("\n".join(rows) + "\n")

    def write(self, mocap_time_s: float, bodies: Sequence[PoseLike]) -> None:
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
