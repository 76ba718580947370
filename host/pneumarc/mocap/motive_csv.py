"""Motive's CSV export (format 1.2x) of rigid bodies, read into a :class:`MocapSeries`.

The layout (OptiTrack, "Data Export: CSV"; every row starts with two cells for the frame
and the time)::

    Format Version,1.23,Take Name,...,Capture Frame Rate,100.000000,...,Rotation Type,Quaternion,
        Length Units,Meters,...                                       (key, value pairs)
    (blank)
    ,Type,Rigid Body,Rigid Body,...,Marker,...
    ,Name,RB 1,RB 1,...
    ,ID,1,1,...
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...
    0,0.000000,qx,qy,qz,qw,x,y,z,err,...

Each rigid body's columns are found by their Type, Name, ID, component and axis cells, not by
position; columns of any other type (markers, rigid-body markers, bones) and the mean marker
error are skipped. Quaternions are x, y, z, w (scalar last); positions are converted from the
file's ``Length Units`` (meters, centimeters or millimeters) to metres. An occluded frame has
empty cells: the body is untracked there, with a NaN pose (so is a body with some of its seven
cells empty, or a row cut short).

IDs: Motive writes a rigid body's streaming id (an integer) in the ID row, and some 2.x
releases its hexadecimal asset id instead; such an id is read as a hexadecimal integer, and
the body is easier selected by name.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.mocap.frames import BodyKey, MocapFrame, MocapSeries, select_bodies

LENGTH_UNITS_M = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}
_HEADER_ROWS = 7  # metadata, blank, Type, Name, ID, component, axis
_QUAT_AXES = ("X", "Y", "Z", "W")
_POS_AXES = ("X", "Y", "Z")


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
        raise PneumaError(f"{_where(source, 5, col)}: rigid body ID {text!r} is neither an integer nor a "
                          "hexadecimal asset id") from None


def _read_info(row: list[str], source: str) -> dict[str, str]:
    if row:
        row = [row[0].lstrip("\ufeff"), *row[1:]]
    if not row or row[0].strip() != "Format Version":
        raise PneumaError(f"{_where(source, 1)}: expected Motive's CSV header starting 'Format Version', got "
                          f"{','.join(row[:2])!r} (export with the header on)")
    return {row[i].strip(): row[i + 1].strip() if i + 1 < len(row) else "" for i in range(0, len(row), 2)}


def _body_columns(rows: list[list[str]], source: str) -> dict[int, tuple[str, list[int]]]:
    """id -> (name, the 7 columns qx, qy, qz, qw, x, y, z) of every rigid body in the header."""
    types, names, ids, comps, axes = rows[2:7]
    if [r[1].strip() if len(r) > 1 else "" for r in (types, names, ids)] != ["Type", "Name", "ID"]:
        raise PneumaError(f"{_where(source, 3)}: expected the Type, Name and ID rows in rows 3-5 (column B)")
    if len(axes) < 2 or axes[0].strip() != "Frame" or not axes[1].strip().startswith("Time"):
        raise PneumaError(f"{_where(source, 7)}: expected the header row 'Frame,Time (Seconds),...'")
    found: dict[int, tuple[str, dict[tuple[str, str], int]]] = {}

    def cell(r: list[str], c: int) -> str:
        return r[c].strip() if c < len(r) else ""

    for c in range(2, len(axes)):
        if cell(types, c) != "Rigid Body":
            continue
        comp, axis = cell(comps, c), cell(axes, c)
        if comp not in ("Rotation", "Position"):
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
        want = [("Rotation", a) for a in _QUAT_AXES] + [("Position", a) for a in _POS_AXES]
        missing = [f"{c} {a}" for c, a in want if (c, a) not in cols]
        if missing:
            raise PneumaError(f"{source}: rigid body {rb_id} ({name}) has no {', '.join(missing)} column "
                              "(export with Rotation Type Quaternion)")
        out[rb_id] = (name, [cols[k] for k in want])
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
    first byte that is not."""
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
        raise PneumaError(f"cannot read the Motive CSV {name}: it is not UTF-8 text ({e.reason} at byte "
                          f"{e.start} of a block); export the take from Motive as CSV") from None


_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


def _not_utf8(path: Path) -> str:
    """Where a file stops being UTF-8, as a one-line message (its bytes are read again to say so)."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        return f"cannot read the Motive CSV {path}: {e.strerror}"
    head = f"cannot read the Motive CSV {path}: it is not UTF-8 text"
    if raw.startswith(_UTF16_BOMS):
        return f"{head} but UTF-16 (a spreadsheet's \"Unicode text\"); export the take from Motive as CSV"
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        return (f"{head}: byte 0x{raw[e.start]:02x} at offset {e.start} (line {line}) is not UTF-8; "
                "export the take from Motive as CSV")
    return f"{head}; export the take from Motive as CSV"  # changed between the two reads


def _read(f: Iterable[str], name: str, bodies: Sequence[BodyKey] | None) -> MotiveTake:
    reader = csv.reader(f)
    try:
        return _read_rows(reader, name, bodies)
    except csv.Error as e:  # a NUL byte, an unterminated quote: binary data, not an export
        raise PneumaError(f"{name}: line {reader.line_num}: not a CSV file ({e}); export the take from Motive "
                          "as CSV") from None


def _read_rows(reader: Iterator[list[str]], name: str, bodies: Sequence[BodyKey] | None) -> MotiveTake:
    rows = []
    for row in reader:
        rows.append(row)
        if len(rows) == _HEADER_ROWS:
            break
    if len(rows) < _HEADER_ROWS:
        raise PneumaError(f"{name}: {len(rows)} rows, expected Motive's {_HEADER_ROWS} header rows")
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
    labels = [[f"{columns[i][0]} {c}" for c in ("Rotation X", "Rotation Y", "Rotation Z", "Rotation W",
                                                  "Position X", "Position Y", "Position Z")] for i in ids]
    numbers, times, poses, tracked = [], [], [], []
    for r, row in enumerate(reader, start=_HEADER_ROWS + 1):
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
