"""NatNet messages to and from pneumarc: the header, the requests, server info (message 1), and
frames (message 7) and model definitions (message 5) as :class:`MocapFrame` and names, read
through :mod:`pneumarc.mocap.natnet_bitstream` (a malformed datagram is a
:class:`NatNetDecodeError`, at most its length in work; nothing here prints).
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

from pneumarc.mocap import natnet_bitstream as nb
from pneumarc.mocap.frames import MocapFrame, RigidBody
from pneumarc.mocap.natnet_bitstream import NatNetDecodeError

__all__ = [
    "NatNetDecodeError",
    "ServerInfo",
    "decode_frame",
    "decode_model_definitions",
    "decode_server_info",
    "encode_connect",
    "encode_request",
    "frame_from_data",
    "split_packet",
]

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

_HEADER = struct.Struct("<HH")
_SERVER_INFO_FIXED = 256 + 4 + 4  # name, server version, NatNet version
_SERVER_INFO_3X = struct.Struct("<QHB4s")  # clock frequency, data port, is multicast, group
_MODELS_CHANGED = 0x02  # frame parameters (NatNet SDK: tracked models changed)
KNOWN_MESSAGES = frozenset(
    {
        NAT_CONNECT,
        NAT_SERVERINFO,
        NAT_REQUEST,
        NAT_RESPONSE,
        NAT_REQUEST_MODELDEF,
        NAT_MODELDEF,
        6,
        NAT_FRAMEOFDATA,
        NAT_MESSAGESTRING,
        NAT_DISCONNECT,
        NAT_KEEPALIVE,
        NAT_UNRECOGNIZED_REQUEST,
    }
)
"""Message ids of the NatNet SDK (6: a request for one frame); any other id is a malformed datagram."""


@dataclass(frozen=True)
class ServerInfo:
    """The reply to a connect request (message 1)."""

    name: str
    server_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_hz: int | None
    """The high-resolution clock of the stamps (NatNet 3.0+); None when the server does not say."""
    data_port: int | None = None
    multicast_group: str | None = None

    @property
    def bitstream(self) -> tuple[int, int]:
        return self.natnet_version[0], self.natnet_version[1]


def split_packet(packet: bytes) -> tuple[int, bytes]:
    """``(message_id, payload)``; the payload is cut to the size the header states."""
    if len(packet) < _HEADER.size:
        raise NatNetDecodeError(f"NatNet packet of {len(packet)} bytes: expected at least the 4-byte header")
    message_id, size = _HEADER.unpack_from(packet)
    if size > len(packet) - _HEADER.size:
        raise NatNetDecodeError(
            f"NatNet message {message_id} says {size} bytes of payload, the datagram has {len(packet) - _HEADER.size}"
        )
    return message_id, packet[_HEADER.size : _HEADER.size + size]


def encode_request(message_id: int, text: str = "") -> bytes:
    """A client request: ``message_id``, then ``text`` NUL-terminated (commands, message 2)."""
    body = text.encode() + b"\0" if message_id == NAT_REQUEST else b""
    return _HEADER.pack(message_id, len(body)) + body


def encode_connect(bitstream: tuple[int, int] = (4, 1)) -> bytes:
    """The connect request (message 0) as NatNet SDK 4.1 sends it: "Ping", and the client's
    NatNet version at byte 265 of a 271-byte payload."""
    body = bytearray(271)
    body[0:4] = b"Ping"
    body[265:269] = bytes((bitstream[0], bitstream[1], 0, 0))
    return _HEADER.pack(NAT_CONNECT, len(body)) + bytes(body)


def decode_server_info(payload: bytes) -> ServerInfo:
    """The payload of message 1: ``sSender`` (name, versions), and from NatNet 3.0 the clock
    frequency, data port and multicast group of ``sSender_Server``."""
    if len(payload) < _SERVER_INFO_FIXED:
        raise NatNetDecodeError(f"server info of {len(payload)} bytes: expected at least {_SERVER_INFO_FIXED}")
    name = payload[:256].split(b"\0", 1)[0].decode("utf-8", "replace")
    server_version = (payload[256], payload[257], payload[258], payload[259])
    natnet_version = (payload[260], payload[261], payload[262], payload[263])
    clock_hz = data_port = group = None
    if natnet_version[0] >= 3:
        if len(payload) < _SERVER_INFO_FIXED + _SERVER_INFO_3X.size:
            raise NatNetDecodeError(
                f"server info of NatNet {natnet_version[0]}.{natnet_version[1]} of "
                f"{len(payload)} bytes: expected at least "
                f"{_SERVER_INFO_FIXED + _SERVER_INFO_3X.size} (sSender_Server)"
            )
        clock, port, is_multicast, group_bytes = _SERVER_INFO_3X.unpack_from(payload, _SERVER_INFO_FIXED)
        clock_hz = clock or None
        data_port = port
        group = socket.inet_ntoa(group_bytes) if is_multicast else None
    return ServerInfo(name, server_version, natnet_version, clock_hz, data_port, group)


def decode_model_definitions(payload: bytes, bitstream: tuple[int, int]) -> dict[int, str]:
    """Rigid-body ids and names from the payload of message 5 (read whole, or NatNetDecodeError)."""
    defs = nb.read_model_definitions(payload, bitstream)
    return {rb_id: name.decode("utf-8", "replace") for rb_id, name in defs.rigid_bodies}


def _seconds(stamp: int, clock_hz: int | None) -> float | None:
    return stamp / clock_hz if clock_hz else None


def decode_frame(
    payload: bytes,
    bitstream: tuple[int, int],
    clock_hz: int | None,
    names: dict[int, str] | None = None,
    host_rx_s: float | None = None,
) -> MocapFrame:
    """The payload of message 7 as a :class:`MocapFrame` with every rigid body it carries.

    ``clock_hz`` (from :class:`ServerInfo`) turns the stamps into seconds; ``names`` (from the
    model definitions) names the bodies, ``"RB <id>"`` when missing. Rigid bodies inside
    skeletons and assets are not included. Raises NatNetDecodeError unless the whole payload
    is read (but for an end-of-data tag), which also catches a frame read as the wrong bitstream.

    ``natnetsdk`` (OptiTrack's Python client) and PyPI ``natnet`` decode the same packets in the
    tests, as independent references: the first trusts the counts in a packet (an 8-byte
    payload kept it busy for minutes) and prints to stdout, the second does not read 4.1's
    precision timestamp, and neither reads a 4.0 frame as the C++ ``PacketClient.cpp`` does.
    """
    return frame_from_data(nb.read_frame(payload, bitstream), bitstream, clock_hz, names, host_rx_s)


def frame_from_data(
    data: nb.FrameData,
    bitstream: tuple[int, int],
    clock_hz: int | None,
    names: dict[int, str] | None = None,
    host_rx_s: float | None = None,
) -> MocapFrame:
    """:func:`decode_frame` after :func:`natnet_bitstream.read_frame`."""
    names = names or {}
    bodies = {
        rb_id: RigidBody(rb_id, names.get(rb_id, f"RB {rb_id}"), pos, rot, tracked)
        for rb_id, pos, rot, tracked in data.rigid_bodies
    }
    mid, received, transmit = (_seconds(stamp, clock_hz) for stamp in data.stamps)
    precision = None
    if data.precision is not None:
        precision = data.precision[0] + data.precision[1] / 2**32
    return MocapFrame(
        frame_number=data.frame_number,
        timestamp_s=data.timestamp,
        exposure_s=data.timestamp if mid is None else mid,
        bodies=bodies,
        host_rx_s=host_rx_s,
        data_received_s=received,
        transmit_s=transmit,
        precision_s=precision,
        models_changed=bool(data.params & _MODELS_CHANGED),
    )
