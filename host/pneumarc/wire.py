"""The PneumaRC wire format, read at import time from ``shared/wire_format.json`` (``shared/wire_format.md``).

Nothing about the layout is written here: frame types, fields, enums and flag bits all come from the
JSON, as the firmware's generated ``wire_format.h`` and ``shared/golden/frames.tsv`` do.
:func:`encode_frame` and :func:`decode_frame` give the framing.
"""

from __future__ import annotations

import binascii
import enum
import json
import operator
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from cobs import cobs

from pneumarc import paths
from pneumarc.errors import PneumaError

Direction = Literal["device", "host"]
FieldValue = int | tuple[int, ...]

# Wire type name -> (struct code, numpy dtype, min, max). The JSON names the types; this is
# what each name means, not a layout.
_TYPES: dict[str, tuple[str, str, int, int]] = {
    "u8": ("B", "u1", 0, 0xFF),
    "i8": ("b", "i1", -0x80, 0x7F),
    "u16": ("H", "<u2", 0, 0xFFFF),
    "i16": ("h", "<i2", -0x8000, 0x7FFF),
    "u32": ("I", "<u4", 0, 0xFFFFFFFF),
    "i32": ("i", "<i4", -0x80000000, 0x7FFFFFFF),
}
# The header fields encode_frame and Frame name explicitly; the JSON must list exactly these.
_HEADER_NAMES = ("type", "seq", "time_us")
CRC_SIZE = 2
SEQ_MODULUS = 1 << 16
TIME_MODULUS = 1 << 32

# Error kinds, as the firmware counts them (link.h FrameError, stats rx_*_errors).
ERROR_KINDS: tuple[str, ...] = ("framing", "crc", "length", "type")


class FrameError(PneumaError):
    """A received frame that was rejected; ``kind`` is one of :data:`ERROR_KINDS`."""

    kind: str = ""


class FramingError(FrameError):
    """Bad COBS, or a frame longer than ``max_frame_bytes``."""

    kind = "framing"


class CrcError(FrameError):
    """The CRC the frame carries is not that of its bytes."""

    kind = "crc"


class LengthError(FrameError):
    """Shorter than a header and a CRC, or a payload length not that of its type."""

    kind = "length"


class FrameTypeError(FrameError):
    """An unknown frame type, or one the receiver does not accept (host frames from the device side)."""

    kind = "type"


class EncodeError(PneumaError, ValueError):
    """The values given cannot make a frame (unknown type, missing or out-of-range field)."""


@dataclass(frozen=True)
class FieldSpec:
    """One payload field: ``count`` is None for a scalar, the array length otherwise."""

    name: str
    type: str
    count: int | None = None
    enum: str | None = None
    flags: str | None = None
    doc: str = ""

    @property
    def size(self) -> int:
        """Bytes on the wire."""
        return struct.calcsize("<" + _TYPES[self.type][0]) * (self.count or 1)


@dataclass(frozen=True)
class FrameSpec:
    """One frame type of the JSON, with the struct that packs its payload."""

    name: str
    id: int
    direction: Direction
    doc: str
    fields: tuple[FieldSpec, ...]
    payload: struct.Struct = field(repr=False, compare=False)

    @property
    def payload_size(self) -> int:
        """Payload bytes, without header and CRC."""
        return self.payload.size

    @property
    def frame_size(self) -> int:
        """Header, payload and CRC: the frame before COBS."""
        return HEADER_SIZE + self.payload.size + CRC_SIZE


@dataclass(frozen=True)
class Frame:
    """A decoded frame. ``fields`` holds ints, and tuples of ints for arrays; enum and flag
    fields stay plain ints (a value the host does not know is still data): convert with e.g.
    ``Waveform(frame.fields["waveform"])`` or ``Status(frame.fields["status"])``."""

    type: str
    type_id: int
    seq: int
    time_us: int
    fields: dict[str, FieldValue]

    @property
    def direction(self) -> Direction:
        """ "device" for frames the device sends, "host" for commands."""
        return FRAME_TYPES[self.type].direction


def _load(path: Path) -> dict[str, Any]:
    try:
        spec = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise PneumaError(f"cannot read the wire format {path}: {e}") from e
    names = tuple(h["name"] for h in spec["header"])
    if names != _HEADER_NAMES:
        raise PneumaError(f"{path}: header: expected fields {_HEADER_NAMES}, got {names}")
    return spec


def _struct(fields: Sequence[Mapping[str, Any]]) -> struct.Struct:
    codes = "".join(f"{f.get('count', '')}{_TYPES[f['type']][0]}" for f in fields)
    return struct.Struct("<" + codes)


SPEC: dict[str, Any] = _load(paths.WIRE_FORMAT)
"""The parsed JSON, as read once at import."""

PROTOCOL_VERSION: int = SPEC["protocol_version"]
BAUD_RATE: int = SPEC["baud_rate"]
MAX_FRAME_BYTES: int = SPEC["max_frame_bytes"]
"""Longest frame, header + payload + CRC, before COBS."""
MAX_ENCODED_BYTES: int = MAX_FRAME_BYTES + MAX_FRAME_BYTES // 254 + 1
"""Longest COBS encoding of a frame, without the delimiter."""

_HEADER = _struct(SPEC["header"])
HEADER_SIZE: int = _HEADER.size

FRAME_TYPES: dict[str, FrameSpec] = {}
"""Frame types by name, in the JSON's order."""
for _f in SPEC["frames"]:
    FRAME_TYPES[_f["name"]] = FrameSpec(
        name=_f["name"],
        id=_f["id"],
        direction=_f["direction"],
        doc=_f.get("doc", ""),
        fields=tuple(
            FieldSpec(
                name=x["name"],
                type=x["type"],
                count=x.get("count"),
                enum=x.get("enum"),
                flags=x.get("flags"),
                doc=x.get("doc", ""),
            )
            for x in _f["fields"]
        ),
        payload=_struct(_f["fields"]),
    )
FRAME_TYPES_BY_ID: dict[int, FrameSpec] = {f.id: f for f in FRAME_TYPES.values()}
if len(FRAME_TYPES_BY_ID) != len(FRAME_TYPES) or len(FRAME_TYPES) != len(SPEC["frames"]):
    raise PneumaError(f"{paths.WIRE_FORMAT}: frame names and ids must be unique")
for _f in FRAME_TYPES.values():
    if _f.frame_size > MAX_FRAME_BYTES:
        raise PneumaError(
            f"{paths.WIRE_FORMAT}: {_f.name}: expected at most {MAX_FRAME_BYTES} bytes, got {_f.frame_size}"
        )
DEVICE_TYPES: frozenset[int] = frozenset(f.id for f in FRAME_TYPES.values() if f.direction == "device")
HOST_TYPES: frozenset[int] = frozenset(f.id for f in FRAME_TYPES.values() if f.direction == "host")


# The enums below are made at run time from the JSON (enum's functional API). A type checker reads
# the members of such an enum from literals only, so to it these classes are Any: a member name is
# checked by the KeyErrors below and by the tests, not by mypy.
def _int_enum(name: str, members: Mapping[str, int]) -> Any:
    return enum.IntEnum(name, dict(members))


def _int_flag(name: str, bits: Mapping[str, int]) -> Any:
    return enum.IntFlag(name, {k: 1 << bit for k, bit in bits.items()})


FrameId: Any = _int_enum("FrameId", {f.name: f.id for f in FRAME_TYPES.values()})
"""Frame type ids by name: ``FrameId.telemetry == 1``."""
ENUMS: dict[str, type[enum.IntEnum]] = {name: _int_enum(name, values) for name, values in SPEC["enums"].items()}
"""The JSON's enums by name: ``ENUMS["waveform"].circular``."""
FLAGS: dict[str, type[enum.IntFlag]] = {name: _int_flag(name, bits) for name, bits in SPEC["flags"].items()}
"""The JSON's flag words by name, bit numbers turned into masks: ``FLAGS["status"].outputs_zero == 4``."""

# Short names for the enums and flags in use; a KeyError here means the JSON renamed one.
Waveform: Any = ENUMS["waveform"]
Board: Any = ENUMS["board"]
ErrorCode: Any = ENUMS["error_code"]
EventCode: Any = ENUMS["event_code"]
Status: Any = FLAGS["status"]
Faults: Any = FLAGS["faults"]


def frame_spec(frame_type: str | int) -> FrameSpec:
    """The spec of a frame type given by name or id; :class:`EncodeError` if there is none."""
    spec = FRAME_TYPES.get(frame_type) if isinstance(frame_type, str) else FRAME_TYPES_BY_ID.get(frame_type)
    if spec is None:
        known = ", ".join(f"{f.name} ({f.id})" for f in FRAME_TYPES.values())
        raise EncodeError(f"frame type: expected one of {known}; got {frame_type!r}")
    return spec


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _int(where: str, wire_type: str, value: Any, enum_name: str | None) -> int:
    if isinstance(value, str) and enum_name is not None:
        members = ENUMS[enum_name].__members__
        if value not in members:
            raise EncodeError(f"{where}: expected one of {', '.join(members)} (enum {enum_name}), got {value!r}")
        return int(members[value])
    try:
        v = operator.index(value)
    except TypeError:
        raise EncodeError(f"{where}: expected an integer ({wire_type}), got {value!r}") from None
    lo, hi = _TYPES[wire_type][2:]
    if not lo <= v <= hi:
        raise EncodeError(f"{where}: expected {lo}..{hi} ({wire_type}), got {v}")
    return v


def encode_payload(frame_type: str | int, fields: Mapping[str, Any]) -> bytes:
    """The payload bytes of one frame. Enum fields also take member names ("circular");
    arrays take any sequence of the right length."""
    spec = frame_spec(frame_type)
    unknown = set(fields) - {f.name for f in spec.fields}
    if unknown:
        raise EncodeError(
            f"{spec.name}: expected fields {[f.name for f in spec.fields]}, got unknown {sorted(unknown)}"
        )
    flat: list[int] = []
    for f in spec.fields:
        where = f"{spec.name}.{f.name}"
        if f.name not in fields:
            raise EncodeError(f"{where}: missing (expected fields {[x.name for x in spec.fields]})")
        value = fields[f.name]
        if f.count is None:
            flat.append(_int(where, f.type, value, f.enum))
            continue
        if isinstance(value, str | bytes) or not hasattr(value, "__len__"):
            raise EncodeError(f"{where}: expected {f.count} values ({f.type}[{f.count}]), got {value!r}")
        if len(value) != f.count:
            raise EncodeError(f"{where}: expected {f.count} values ({f.type}[{f.count}]), got {len(value)}")
        flat.extend(_int(f"{where}[{i}]", f.type, v, f.enum) for i, v in enumerate(value))
    return spec.payload.pack(*flat)


def encode_frame(frame_type: str | int, seq: int, time_us: int, fields: Mapping[str, Any]) -> bytes:
    """The wire bytes of one frame: COBS of header, payload and CRC16-LE, then the 0x00 delimiter.

    ``frame_type`` is a name ("start_waveform") or an id (131). ``seq`` must be 0..65535 and
    ``time_us`` 0..2**32-1 (wrapping is the sender's business). Raises :class:`EncodeError`.
    """
    spec = frame_spec(frame_type)
    header = _HEADER.pack(
        spec.id,
        _int(f"{spec.name} header.seq", "u16", seq, None),
        _int(f"{spec.name} header.time_us", "u32", time_us, None),
    )
    body = header + encode_payload(spec.id, fields)
    return cobs.encode(body + struct.pack("<H", crc16(body))) + b"\x00"


def _unpack_payload(spec: FrameSpec, payload: bytes) -> dict[str, FieldValue]:
    flat = spec.payload.unpack(payload)
    out: dict[str, FieldValue] = {}
    i = 0
    for f in spec.fields:
        if f.count is None:
            out[f.name] = flat[i]
            i += 1
        else:
            out[f.name] = tuple(flat[i : i + f.count])
            i += f.count
    return out


def decode_body(body: bytes, direction: Direction | None = None) -> Frame:
    """Checks and decodes a COBS-decoded frame (header, payload, CRC). See :func:`decode_frame`."""
    if len(body) > MAX_FRAME_BYTES:
        raise FramingError(f"frame: expected at most {MAX_FRAME_BYTES} bytes before COBS, got {len(body)}")
    if len(body) < HEADER_SIZE + CRC_SIZE:
        raise LengthError(
            f"frame: expected at least {HEADER_SIZE + CRC_SIZE} bytes "
            f"({HEADER_SIZE} header + {CRC_SIZE} CRC), got {len(body)}"
        )
    data, (sent,) = body[:-CRC_SIZE], struct.unpack("<H", body[-CRC_SIZE:])
    computed = crc16(data)
    if computed != sent:
        raise CrcError(f"CRC: the frame carries 0x{sent:04x}, its {len(data)} bytes give 0x{computed:04x}")
    type_id, seq, time_us = _HEADER.unpack_from(data)
    spec = FRAME_TYPES_BY_ID.get(type_id)
    if spec is None:
        known = ", ".join(str(i) for i in FRAME_TYPES_BY_ID)
        raise FrameTypeError(f"frame type: expected one of {known}, got {type_id} (0x{type_id:02x})")
    if direction is not None and spec.direction != direction:
        raise FrameTypeError(
            f"frame type: expected a {direction} frame, got {spec.direction} frame {spec.name} ({type_id})"
        )
    payload = data[HEADER_SIZE:]
    if len(payload) != spec.payload_size:
        raise LengthError(f"{spec.name} payload: expected {spec.payload_size} bytes, got {len(payload)}")
    return Frame(spec.name, type_id, seq, time_us, _unpack_payload(spec, payload))


def decode_frame(frame: bytes, direction: Direction | None = None) -> Frame:
    """Decodes one frame from the wire, its 0x00 delimiter already removed.

    ``direction``: accept only "device" frames (what the host reads) or only "host" frames
    (what the firmware reads); None accepts every known type. Raises a :class:`FrameError`
    subclass: :class:`FramingError` (bad COBS, too long), :class:`LengthError`,
    :class:`CrcError` or :class:`FrameTypeError`, checked in that order as the firmware does.

    A frame on the link is ``COBS(header || payload || crc16_le(header || payload)) || 0x00``
    with the CRC-16/CCITT-FALSE of ``binascii.crc_hqx(data, 0xFFFF)``. :func:`encode_frame`
    builds those bytes, delimiter included; :func:`decode_frame` checks one frame (delimiter
    removed) by the firmware's rules, in the firmware's order (COBS and size, length, CRC, type,
    payload length), and raises a :class:`FrameError` whose ``kind`` is the counter it belongs to.

    >>> frame = decode_frame(encode_frame("ping", seq=1, time_us=0, fields={})[:-1])
    >>> frame.type, frame.seq
    ('ping', 1)
    """
    if len(frame) > MAX_ENCODED_BYTES:
        raise FramingError(
            f"frame: expected at most {MAX_ENCODED_BYTES} bytes between delimiters "
            f"({MAX_FRAME_BYTES} before COBS), got {len(frame)}"
        )
    try:
        body = cobs.decode(frame)
    except cobs.DecodeError as e:
        raise FramingError(f"COBS: {e} ({len(frame)} bytes: {bytes(frame[:16]).hex()})") from None
    return decode_body(body, direction)


def frame_dtype(frame_type: str | int) -> np.dtype:
    """A packed numpy structured dtype for one COBS-decoded frame: header fields, payload fields
    (arrays as sub-arrays) and ``crc``, so ``np.frombuffer(b"".join(bodies), frame_dtype(...))``
    decodes many frames at once. The caller checks CRC and length first (:func:`decode_body`)."""
    spec = frame_spec(frame_type)
    header = [(h["name"], _TYPES[h["type"]][1]) for h in SPEC["header"]]
    payload = [(f.name, _TYPES[f.type][1], (f.count,)) if f.count else (f.name, _TYPES[f.type][1]) for f in spec.fields]
    names = [x[0] for x in header + payload] + ["crc"]
    if len(set(names)) != len(names):
        raise EncodeError(f"{spec.name}: field names clash with the header or crc: {names}")
    dt = np.dtype(header + payload + [("crc", "<u2")])
    assert dt.itemsize == spec.frame_size, (dt.itemsize, spec.frame_size)
    return dt


TELEMETRY_DTYPE: np.dtype = frame_dtype("telemetry")
"""One COBS-decoded telemetry frame (header, payload, CRC) as a packed structured dtype."""
