"""NatNet packets to :class:`MocapFrame`: OptiTrack's own depacketizer, wrapped.

Frames of data (message 7) and model definitions (message 5) are decoded by the unpacking
code of ``natnetsdk`` (PyPI, Apache-2.0: the Python client of OptiTrack's NatNet SDK 4.1,
pinned in requirements.txt), which reads NatNet 3.x and 4.x frames whole: every section,
the 4.1 byte counts and assets, the three high-resolution stamps (3.0+) and the precision
timestamp (4.1). PyPI ``natnet`` 0.3.0 does not read the precision timestamp and so takes its
first bytes for the frame's parameters in every 4.1 frame.

Two corrections to ``natnetsdk`` 4.1.1, both after the SDK's C++ ``PacketClient.cpp``:

- it reads a precision timestamp in every 4.x frame, where the C++ client (and its own
  comment) has one from 4.1 on, so a 4.0 frame is decoded along its 3.x path, which is the
  4.0 layout;
- Motive ends a frame with a 4-byte end-of-data tag after the parameters, which the C++
  client reads and ``natnetsdk`` leaves: a frame may end there, or 4 bytes later.

Only the decoder of ``natnetsdk`` is used: its client prints every frame to stdout, hands its
callbacks neither the stamps nor the tracking flag, and its ``shutdown()`` never returns when
no datagram comes (a thread stays blocked in ``recvfrom``). :mod:`pneumarc.mocap.natnet_client`
has its own sockets. The server info (message 1) is read here, since ``natnetsdk`` stops
before the high-resolution clock frequency that the stamps need.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

from natnetsdk.NatNetClient import NatNetClient as _SdkClient

from pneumarc.errors import PneumaError
from pneumarc.mocap.frames import MocapFrame, RigidBody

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
_END_OF_DATA_BYTES = 4  # the tag after a frame's parameters (NatNet SDK PacketClient.cpp: "eod")

# One instance for its unpacking methods only (its __init__ opens nothing). The methods are
# name-mangled privates of natnetsdk 4.1.1: the version is pinned, and the tests decode
# packets built byte by byte from the published layout through them.
_sdk = _SdkClient()
_unpack_mocap_data = _sdk._NatNetClient__unpack_mocap_data
_unpack_data_descriptions = _sdk._NatNetClient__unpack_data_descriptions


class NatNetDecodeError(PneumaError):
    """A packet that does not decode as the bitstream it was read as."""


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
        raise NatNetDecodeError(f"NatNet message {message_id} says {size} bytes of payload, "
                                f"the datagram has {len(packet) - _HEADER.size}")
    return message_id, packet[_HEADER.size:_HEADER.size + size]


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
    if natnet_version[0] >= 3 and len(payload) >= _SERVER_INFO_FIXED + _SERVER_INFO_3X.size:
        clock, port, is_multicast, group_bytes = _SERVER_INFO_3X.unpack_from(payload, _SERVER_INFO_FIXED)
        clock_hz = clock or None
        data_port = port
        group = socket.inet_ntoa(group_bytes) if is_multicast else None
    return ServerInfo(name, server_version, natnet_version, clock_hz, data_port, group)


def decode_model_definitions(payload: bytes, bitstream: tuple[int, int]) -> dict[int, str]:
    """Rigid-body ids and names from the payload of message 5."""
    try:
        result = _unpack_data_descriptions(payload, len(payload), *bitstream)
    except (struct.error, IndexError, ValueError, UnicodeDecodeError) as e:
        raise NatNetDecodeError(f"model definitions do not decode as NatNet {bitstream[0]}.{bitstream[1]}: {e}") from e
    if not isinstance(result, tuple):  # natnetsdk returns a bare offset on an unknown data set type
        raise NatNetDecodeError(f"model definitions have a data set natnetsdk does not know (NatNet "
                                f"{bitstream[0]}.{bitstream[1]}), after {result} of {len(payload)} bytes")
    _offset, descriptions = result
    return {int(d.id_num): bytes(d.sz_name).decode("utf-8", "replace") for d in descriptions.rigid_body_list}


def _seconds(stamp: int, clock_hz: int | None) -> float | None:
    return stamp / clock_hz if clock_hz and stamp >= 0 else None


def decode_frame(payload: bytes, bitstream: tuple[int, int], clock_hz: int | None,
                 names: dict[int, str] | None = None, host_rx_s: float | None = None) -> MocapFrame:
    """The payload of message 7 as a :class:`MocapFrame` with every rigid body it carries.

    ``clock_hz`` (from :class:`ServerInfo`) turns the stamps into seconds; ``names`` (from the
    model definitions) names the bodies, ``"RB <id>"`` when missing. Rigid bodies inside
    skeletons and assets are not included. Raises NatNetDecodeError unless the whole payload
    is read (but for an end-of-data tag), which also catches a frame read as the wrong bitstream.
    """
    major, minor = bitstream
    sdk_version = (3, 1) if bitstream == (4, 0) else bitstream  # see the module docstring
    try:
        offset, data = _unpack_mocap_data(payload, len(payload), *sdk_version)
    except (struct.error, IndexError, ValueError, UnicodeDecodeError) as e:
        raise NatNetDecodeError(f"frame of data does not decode as NatNet {major}.{minor}: {e}") from e
    if len(payload) - offset not in (0, _END_OF_DATA_BYTES):
        raise NatNetDecodeError(f"frame of data does not decode as NatNet {major}.{minor}: "
                                f"read {offset} of {len(payload)} bytes")
    names = names or {}
    bodies = {}
    for rb in data.rigid_body_data.rigid_body_list:
        rb_id = int(rb.id_num)
        bodies[rb_id] = RigidBody(rb_id, names.get(rb_id, f"RB {rb_id}"), tuple(rb.pos), tuple(rb.rot),
                                  bool(rb.tracking_valid))
    s = data.suffix_data
    exposure = received = transmit = precision = None
    if major >= 3:
        exposure = _seconds(s.stamp_camera_mid_exposure, clock_hz)
        received = _seconds(s.stamp_data_received, clock_hz)
        transmit = _seconds(s.stamp_transmit, clock_hz)
    if bitstream >= (4, 1):
        precision = (s.prec_timestamp_secs & 0xFFFFFFFF) + (s.prec_timestamp_frac_secs & 0xFFFFFFFF) / 2**32
    return MocapFrame(
        frame_number=int(data.prefix_data.frame_number),
        timestamp_s=float(s.timestamp),
        exposure_s=float(s.timestamp) if exposure is None else exposure,
        bodies=bodies,
        host_rx_s=host_rx_s,
        data_received_s=received,
        transmit_s=transmit,
        precision_s=precision,
        models_changed=bool(s.param & _MODELS_CHANGED),
    )
