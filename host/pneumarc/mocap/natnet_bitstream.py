"""NatNet bitstreams 3.0, 3.1, 4.0 and 4.1: frames of data (message 7) and model definitions
(message 5) read with every count and length checked against the bytes that remain, so the work
on a datagram never exceeds its length. The layout is the NatNet SDK 4.1 ``PacketClient.cpp``
(``NatNetTypes.h`` for the fields); what changed between the bitstreams is listed in
``tests/host/test_mocap_natnet_packets.py``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NoReturn

from pneumarc.errors import PneumaError

BITSTREAMS: tuple[tuple[int, int], ...] = ((3, 0), (3, 1), (4, 0), (4, 1))
END_OF_DATA_BYTES = 4  # Motive's tag after a frame's parameters (PacketClient.cpp: "eod")

_I32 = struct.Struct("<i")
_II = struct.Struct("<ii")
_BODY = struct.Struct("<i3f4ffh")  # id, position, quaternion x y z w, mean marker error, params (bit 0: tracked)
_MARKER_XYZ = 12  # f32 x, y, z
_LABELED_MARKER = 26  # id i32, position 3f, size f32, params i16, residual f32 (3.0+)
_ASSET_MARKER = 26  # id i32, position 3f, size f32, params i16, residual f32
_SUFFIX_3X = struct.Struct("<IIdQQQh")  # timecode, subframe, timestamp, 3 hi-res stamps, params
_SUFFIX_41 = struct.Struct("<IIdQQQIIh")  # ... and the precision timestamp (s, 2^-32 s) before params
_RB_DESC = struct.Struct("<ii3f")  # id, parent id, offset
_RB_DESC_LEAST = 1 + _RB_DESC.size + 4  # name, fixed part, marker count
_PLATE_DESC_FIXED = 4 + 4 + 12 + 144 * 4 + 12 * 4 + 4 + 4  # width, length, origin, cal matrix, corners, 2 types
_CAMERA_DESC = 28  # position 3f, orientation 4f
_ASSET_MARKER_DESC = struct.Struct("<i3ffh")  # after the name: id, position, size, params
_DATASET_RIGID_BODY = 1


class NatNetDecodeError(PneumaError):
    """A datagram that does not decode as the bitstream it was read as (one line); nothing here prints.

    A count is checked (count times the least size of one item must fit in the bytes left)
    before its loop runs, and each item is read through bounded reads: the readers count their
    steps (each consumes at least one byte) and the fuzz run ``tools/fuzz_natnet.py`` checks
    them. From 4.1, every section and data set states its byte count: it bounds what is read
    inside it and must equal what was read. Anything else is this error."""

    steps: int = 0
    """The reader's steps when it stopped (see :class:`FrameData`)."""


@dataclass(frozen=True)
class FrameData:
    """The fields of message 7 that pneumarc uses; ``steps`` is the reader's work (bounded reads)."""

    frame_number: int
    rigid_bodies: tuple[tuple[int, tuple[float, float, float], tuple[float, float, float, float], bool], ...]
    """Top-level rigid bodies: id, position, quaternion (x, y, z, w), tracking valid."""
    timestamp: float
    stamps: tuple[int, int, int]
    """Mid-exposure, data received, transmit, on the server's high-resolution clock (3.0+)."""
    precision: tuple[int, int] | None
    """4.1's precision timestamp: seconds, fraction in 2^-32 s; None before 4.1."""
    params: int
    steps: int


@dataclass(frozen=True)
class ModelDefinitions:
    """The top-level rigid-body descriptions of message 5 (id, raw name); ``steps`` as in FrameData."""

    rigid_bodies: tuple[tuple[int, bytes], ...]
    steps: int


class _Reader:
    """Bounded little-endian reads over one payload; every failure names the byte it happened at."""

    __slots__ = ("data", "pos", "end", "steps", "context")

    def __init__(self, data: bytes, context: str) -> None:
        self.data = data
        self.pos = 0
        self.end = len(data)
        self.steps = 0
        self.context = context

    def fail(self, detail: str) -> NoReturn:
        e = NatNetDecodeError(f"{self.context}: {detail}")
        e.steps = self.steps
        raise e

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        pos = self.pos
        if st.size > self.end - pos:
            self.fail(f"{what} at byte {pos} needs {st.size} bytes, {self.end - pos} remain")
        self.pos = pos + st.size
        self.steps += 1
        return st.unpack_from(self.data, pos)

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def skip(self, n: int, what: str) -> int:
        """Steps over ``n`` bytes (checked) and returns where they start."""
        pos = self.pos
        if n > self.end - pos:
            self.fail(f"{what} at byte {pos} needs {n} bytes, {self.end - pos} remain")
        self.pos = pos + n
        return pos

    def count(self, what: str, least: int) -> int:
        """A count i32 of items of at least ``least`` bytes each, checked against the bytes left."""
        at = self.pos
        if self.end - at < 4:
            self.fail(f"{what} count at byte {at} needs 4 bytes, {self.end - at} remain")
        (n,) = _I32.unpack_from(self.data, at)
        self.pos = at + 4
        self.steps += 1
        if n < 0:
            self.fail(f"{what} count {n} at byte {at} is negative")
        left = self.end - self.pos
        if n * least > left:
            self.fail(f"{what} count {n} at byte {at} needs at least {n * least} bytes, {left} remain")
        return n

    def cstr(self, what: str) -> bytes:
        pos = self.pos
        nul = self.data.find(b"\0", pos, self.end)
        if nul < 0:
            self.fail(f"{what} at byte {pos} has no terminating NUL in the {self.end - pos} bytes that remain")
        self.pos = nul + 1
        self.steps += 1
        return self.data[pos:nul]

    def open_block(self, what: str) -> int:
        """4.1's byte count of the block that follows: reads are held inside it; returns the outer end."""
        at = self.pos
        if self.end - at < 4:
            self.fail(f"{what} byte count at byte {at} needs 4 bytes, {self.end - at} remain")
        (n,) = _I32.unpack_from(self.data, at)
        self.pos = at + 4
        self.steps += 1
        if n < 0 or n > self.end - self.pos:
            self.fail(f"{what} byte count {n} at byte {at}: {self.end - self.pos} bytes remain")
        outer = self.end
        self.end = self.pos + n
        return outer

    def close_block(self, what: str, outer: int) -> None:
        if self.pos != self.end:
            self.fail(f"the {what} block ends at byte {self.pos}; its byte count says at byte {self.end}")
        self.end = outer


def _context(kind: str, bitstream: tuple[int, int]) -> str:
    return f"{kind} does not decode as NatNet {bitstream[0]}.{bitstream[1]}"


def _check_bitstream(bitstream: tuple[int, int], kind: str) -> None:
    if tuple(bitstream) not in BITSTREAMS:
        valid = ", ".join(f"{a}.{b}" for a, b in BITSTREAMS)
        raise NatNetDecodeError(f"{_context(kind, bitstream)}: this decoder reads bitstreams {valid}")


def _section(r: _Reader, what: str, least: int, sized: bool) -> tuple[int, int]:
    """A frame section's count [and 4.1 byte count]: (count, outer end or -1)."""
    n = r.count(what, least)
    if not sized:
        return n, -1
    outer = r.open_block(what)
    if n * least > r.end - r.pos:
        r.fail(f"{what} count {n} needs at least {n * least} bytes; the section's byte count says {r.end - r.pos}")
    return n, outer


def _end_section(r: _Reader, what: str, outer: int) -> None:
    if outer >= 0:
        r.close_block(what, outer)


def _channels(r: _Reader, what: str) -> None:
    """A force plate's or a device's data: id, channels, each a frame count and that many f32."""
    r.unpack(_I32, what)  # id
    for _ in range(r.count(f"{what} channel", 4)):
        r.skip(4 * r.count(f"{what} frame", 4), f"{what} frames")


def read_frame(payload: bytes, bitstream: tuple[int, int]) -> FrameData:
    """The payload of message 7 (after the 4-byte header); it must be read whole, but for an
    end-of-data tag. Raises NatNetDecodeError, naming the field and byte, on anything else."""
    kind = "frame of data"
    _check_bitstream(bitstream, kind)
    payload = bytes(payload)
    r = _Reader(payload, _context(kind, bitstream))
    sized = bitstream >= (4, 1)
    frame_number = r.i32("frame number")

    n, outer = _section(r, "marker set", 1 + 4, sized)
    for _ in range(n):
        r.cstr("marker set name")
        r.skip(_MARKER_XYZ * r.count("marker set marker", _MARKER_XYZ), "marker set markers")
    _end_section(r, "marker set", outer)

    n, outer = _section(r, "legacy marker", _MARKER_XYZ, sized)
    r.skip(n * _MARKER_XYZ, "legacy markers")
    _end_section(r, "legacy marker", outer)

    n, outer = _section(r, "rigid body", _BODY.size, sized)
    start = r.skip(n * _BODY.size, "rigid bodies")
    bodies = tuple(
        (b[0], b[1:4], b[4:8], bool(b[9] & 1)) for b in _BODY.iter_unpack(payload[start : start + n * _BODY.size])
    )
    r.steps += n
    _end_section(r, "rigid body", outer)

    n, outer = _section(r, "skeleton", 8, sized)
    for _ in range(n):
        r.i32("skeleton id")
        r.skip(_BODY.size * r.count("skeleton rigid body", _BODY.size), "skeleton rigid bodies")
    _end_section(r, "skeleton", outer)

    if sized:  # assets (4.1)
        n, outer = _section(r, "asset", 12, sized)
        for _ in range(n):
            r.i32("asset id")
            r.skip(_BODY.size * r.count("asset rigid body", _BODY.size), "asset rigid bodies")
            r.skip(_ASSET_MARKER * r.count("asset marker", _ASSET_MARKER), "asset markers")
        _end_section(r, "asset", outer)

    n, outer = _section(r, "labeled marker", _LABELED_MARKER, sized)
    r.skip(n * _LABELED_MARKER, "labeled markers")
    _end_section(r, "labeled marker", outer)

    for what in ("force plate", "device"):
        n, outer = _section(r, what, 8, sized)
        for _ in range(n):
            _channels(r, what)
        _end_section(r, what, outer)

    if sized:
        _tc, _sub, timestamp, s1, s2, s3, p_s, p_frac, params = r.unpack(_SUFFIX_41, "frame suffix")
        precision: tuple[int, int] | None = (p_s, p_frac)
    else:
        _tc, _sub, timestamp, s1, s2, s3, params = r.unpack(_SUFFIX_3X, "frame suffix")
        precision = None
    if r.end - r.pos not in (0, END_OF_DATA_BYTES):
        r.fail(f"read {r.pos} of {len(payload)} bytes")
    return FrameData(frame_number, bodies, timestamp, (s1, s2, s3), precision, params, r.steps)


def _rigid_body_description(r: _Reader, major: int) -> tuple[int, bytes]:
    name = r.cstr("rigid body name")
    rb_id = r.unpack(_RB_DESC, "rigid body description")[0]
    m = r.count("rigid body marker", 16 + (1 if major >= 4 else 0))  # offset 3f, active label i32 [, name]
    r.skip(16 * m, "rigid body marker offsets and labels")
    if major >= 4:
        for _ in range(m):
            r.cstr("rigid body marker name")
    return rb_id, name


def _names(r: _Reader, what: str) -> None:
    for _ in range(r.count(what, 1)):
        r.cstr(what)


def _description(r: _Reader, kind: int, major: int) -> tuple[int, bytes] | None:
    """One data set of message 5; the rigid body's (id, name) for type 1, else None."""
    if kind == 0:  # marker set: name, marker names
        r.cstr("marker set name")
        _names(r, "marker set marker name")
    elif kind == _DATASET_RIGID_BODY:
        return _rigid_body_description(r, major)
    elif kind == 2:  # skeleton: name, id, bones
        r.cstr("skeleton name")
        r.i32("skeleton id")
        for _ in range(r.count("skeleton rigid body", _RB_DESC_LEAST)):
            _rigid_body_description(r, major)
    elif kind == 3:  # force plate: id, serial, fixed geometry and calibration, channel names
        r.i32("force plate id")
        r.cstr("force plate serial number")
        r.skip(_PLATE_DESC_FIXED, "force plate description")
        _names(r, "force plate channel name")
    elif kind == 4:  # device: id, name, serial, device type, channel data type, channel names
        r.i32("device id")
        r.cstr("device name")
        r.cstr("device serial number")
        r.unpack(_II, "device types")
        _names(r, "device channel name")
    elif kind == 5:  # camera: name, position, orientation
        r.cstr("camera name")
        r.skip(_CAMERA_DESC, "camera pose")
    elif kind == 6:  # asset: name, type, id, rigid bodies, markers
        r.cstr("asset name")
        r.unpack(_II, "asset type and id")
        for _ in range(r.count("asset rigid body", _RB_DESC_LEAST)):
            _rigid_body_description(r, major)
        for _ in range(r.count("asset marker", 1 + _ASSET_MARKER_DESC.size)):
            r.cstr("asset marker name")
            r.unpack(_ASSET_MARKER_DESC, "asset marker description")
    else:
        r.fail(f"data set type {kind} at byte {r.pos - 4} is not one of NatNet's (0-6)")
    return None


def read_model_definitions(payload: bytes, bitstream: tuple[int, int]) -> ModelDefinitions:
    """The payload of message 5, read whole. A 4.1 data set of an unknown type is skipped by its
    byte count; before 4.1 it is an error, as nothing says where it ends."""
    kind_name = "model definitions"
    _check_bitstream(bitstream, kind_name)
    payload = bytes(payload)
    r = _Reader(payload, _context(kind_name, bitstream))
    sized = bitstream >= (4, 1)
    major = bitstream[0]
    bodies = []
    for _ in range(r.count("data set", 8 if sized else 4)):
        kind = r.i32("data set type")
        if sized:
            outer = r.open_block("data set")
            if 0 <= kind <= 6:
                got = _description(r, kind, major)
            else:
                r.skip(r.end - r.pos, "unknown data set")
                got = None
            r.close_block("data set", outer)
        else:
            got = _description(r, kind, major)
        if got is not None:
            bodies.append(got)
    if r.pos != len(payload):
        r.fail(f"read {r.pos} of {len(payload)} bytes")
    return ModelDefinitions(tuple(bodies), r.steps)
