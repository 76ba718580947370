"""A NatNet server for the virtual rig's mocap: Motive's streaming bitstream, 3.x and 4.1.

:class:`NatNetServer` streams the frames and answers the command port; its docstring has the
packets' layout. :func:`parse_natnet_url` reads the endpoint's ``natnet://`` URL.
"""

from __future__ import annotations

import functools
import math
import socket
import struct
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from pneumarc.errors import PneumaError
from pneumarc.sim.plant import RIGID_BODY_NAMES, RigidBodyPose

# Message ids (NatNet SDK: NAT_*).
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
SUPPORTED_VERSIONS: tuple[tuple[int, int], ...] = ((3, 0), (3, 1), (4, 1))
DEFAULT_VERSION = (4, 1)
HIGH_RES_CLOCK_HZ = 1_000_000
SERVER_NAME = "PneumaRC virtual rig"
# What Motive release streams each bitstream (server version in the server info).
_SERVER_VERSION = {3: (2, 3, 0, 0), 4: (3, 1, 0, 0)}
DATASET_RIGID_BODY = 1
_RB_TRACKED = 0x01
_UNSUBSCRIBE_AFTER_S = 10.0  # unicast clients send keep-alives every couple of seconds
_NO_OP_COMMANDS = ("TimelinePlay", "TimelineStop", "SetPlaybackCurrentFrame", "LiveMode", "EditMode")

_RIGID_BODY = struct.Struct("<i3f4ffh")
_HEADER = struct.Struct("<HH")


def parse_version(text: str) -> tuple[int, int]:
    """``"4"`` (= 4.1), ``"3"`` (= 3.1) or ``"M.m"`` as a supported (major, minor) bitstream."""
    text = str(text).strip()
    aliases = {"3": (3, 1), "4": (4, 1)}
    if text in aliases:
        return aliases[text]
    try:
        major, minor = (int(p) for p in text.split(".")[:2])
    except ValueError:
        major = minor = -1
    if (major, minor) not in SUPPORTED_VERSIONS:
        valid = ", ".join(f"{a}.{b}" for a, b in SUPPORTED_VERSIONS)
        raise PneumaError(f"unsupported NatNet bitstream {text!r}: expected 3 (= 3.1), 4 (= 4.1) or one of {valid}")
    return major, minor


@functools.lru_cache(maxsize=16)
def _frame_layout(
    version: tuple[int, int], n_bodies: int
) -> tuple[struct.Struct, tuple[int, int], tuple[int, ...], tuple[int, ...]]:
    """The frame-of-data packet for ``n_bodies`` rigid bodies as one struct (the layout in
    :class:`NatNetServer`'s docstring), with the fixed fields before and after the bodies: the
    rig sends a frame every step, and one ``pack`` costs a fraction of packing and joining the
    parts."""
    major, minor = version
    sized = (major, minor) >= (4, 1)
    empty = (0, 0) if sized else (0,)  # count [, byte_count]: an empty list
    bodies = (n_bodies, n_bodies * _RIGID_BODY.size) if sized else (n_bodies,)
    n_empty_after = 5 if sized else 4  # skeletons, [assets,] labeled markers, force plates, devices
    fmt = (
        "<HHi"
        + "i" * (2 * len(empty) + len(bodies))
        + _RIGID_BODY.format[1:] * n_bodies
        + "i" * (len(empty) * n_empty_after)
        + "IId"
        + ("QQQ" if major >= 3 else "")
        + ("II" if major >= 4 else "")
        + "h"
    )
    frame = struct.Struct(fmt)
    return frame, (NAT_FRAMEOFDATA, frame.size - _HEADER.size), (*empty, *empty, *bodies), empty * n_empty_after


def encode_frame_of_data(
    frame_number: int,
    bodies: Iterable[RigidBodyPose],
    timestamp_s: float,
    stamp_mid_exposure: int,
    stamp_data_received: int,
    stamp_transmit: int,
    version: tuple[int, int] = DEFAULT_VERSION,
) -> bytes:
    """One frame-of-data packet (message 7) carrying ``bodies`` and the mocap clock's stamps.

    Clocks: every time in a frame is the mocap clock, which the rig sets to its simulated time
    plus a fixed offset (``sim/README.md``, "Time"). The high-resolution clock ticks at 1 MHz, so
    the three stamps are microseconds of that clock.
    """
    bodies = tuple(bodies)
    frame, head, before, after = _frame_layout(version, len(bodies))
    values: list[int | float] = [*head, frame_number, *before]
    for b in bodies:
        values += (b.id, *b.position, *b.orientation, 0.0, _RB_TRACKED)
    values += after
    values += (0, 0, timestamp_s)  # no SMPTE timecode on the virtual rig
    if version[0] >= 3:
        values += (stamp_mid_exposure, stamp_data_received, stamp_transmit)
    if version[0] >= 4:
        secs = math.floor(timestamp_s)
        values += (secs & 0xFFFFFFFF, min(int((timestamp_s - secs) * 4294967296.0), 0xFFFFFFFF))
    values.append(0)  # params: not recording, tracked models unchanged
    return frame.pack(*values)


def encode_server_info(version: tuple[int, int], data_port: int, multicast_group: str | None = None) -> bytes:
    """The server-info packet (message 1) that answers a connect request."""
    major, minor = version
    payload = SERVER_NAME.encode().ljust(256, b"\0") + bytes(_SERVER_VERSION[major]) + bytes((major, minor, 0, 0))
    if major >= 3:
        group = socket.inet_aton(multicast_group) if multicast_group else bytes(4)
        payload += struct.pack("<QHB", HIGH_RES_CLOCK_HZ, data_port, 1 if multicast_group else 0) + group
    return _HEADER.pack(NAT_SERVERINFO, len(payload)) + payload


def encode_model_definitions(ids: Sequence[int], version: tuple[int, int]) -> bytes:
    """The model-definitions packet (message 5): one rigid-body description per id."""
    major, minor = version
    parts = [struct.pack("<i", len(ids))]
    for rb_id in ids:
        desc = RIGID_BODY_NAMES.get(rb_id, f"RB {rb_id}").encode() + b"\0" + struct.pack("<ii3f", rb_id, -1, 0, 0, 0)
        if major >= 3:
            desc += struct.pack("<i", 0)  # markers: none on the virtual rig
        head = (
            struct.pack("<ii", DATASET_RIGID_BODY, len(desc))
            if (major, minor) >= (4, 1)
            else struct.pack("<i", DATASET_RIGID_BODY)
        )
        parts.append(head + desc)
    payload = b"".join(parts)
    return _HEADER.pack(NAT_MODELDEF, len(payload)) + payload


def _response(payload: bytes) -> bytes:
    return _HEADER.pack(NAT_RESPONSE, len(payload)) + payload


@dataclass(frozen=True)
class NatNetEndpoint:
    """What a mocap URL names (see the module docstring)."""

    host: str
    data_port: int
    command_port: int
    version: tuple[int, int]

    @property
    def url(self) -> str:
        return (
            f"natnet://{self.host}:{self.data_port}?command_port={self.command_port}"
            f"&bitstream={self.version[0]}.{self.version[1]}"
        )


def parse_natnet_url(url: str) -> NatNetEndpoint:
    """Reads ``natnet://HOST:DATA_PORT?command_port=N&bitstream=M.m`` (both queries optional)."""
    parts = urlsplit(url)
    if parts.scheme != "natnet" or not parts.hostname:
        raise PneumaError(f"expected a mocap URL natnet://HOST:DATA_PORT[?command_port=N&bitstream=M.m], got {url!r}")
    query = parse_qs(parts.query)
    try:
        command_port = int(query.get("command_port", [DEFAULT_COMMAND_PORT])[0])
        data_port = parts.port or DEFAULT_DATA_PORT
    except ValueError as e:
        raise PneumaError(f"bad port in mocap URL {url!r}: {e}") from e
    version = parse_version(query.get("bitstream", ["4.1"])[0])
    return NatNetEndpoint(parts.hostname, data_port, command_port, version)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that nothing has bound now (for a data port given as 0: frames go
    *to* the data port, so 0 would name no port a client can listen on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


class NatNetServer:
    """Streams frames to ``host:data_port`` over UDP and answers requests on the command port.

    ``command_port`` 0 takes any free port (:attr:`command_port` then says which); so does
    ``data_port`` 0 (:attr:`data_port`, and :attr:`url`, say which). With
    ``unicast`` the server also sends every frame to each client that connected through the
    command port, as Motive does in unicast mode (clients keep themselves subscribed with
    keep-alives); without it a client listens on the data port, as with Motive's multicast.

    The endpoint is named by a URL, ``natnet://HOST:DATA_PORT?command_port=N&bitstream=M.m``:
    frames arrive as UDP datagrams on ``DATA_PORT`` at ``HOST`` (127.0.0.1 on the virtual rig);
    commands (connect, model definitions, bitstream queries) go to ``HOST:command_port``.
    :func:`parse_natnet_url` reads it back.

    Packets are little-endian, ``message_id u16, payload_bytes u16, payload``, written to the
    layout that OptiTrack's NatNet SDK decodes (its ``NatNetClient.py`` of SDK 4.1; NatNet 3.x is
    the same without the 4.x additions):

    frame of data (message 7)
        ``frame_number i32``; then for marker sets, legacy "other" markers, rigid bodies,
        skeletons, [assets, 4.1+], labeled markers, force plates and devices: ``count i32``
        [``byte_count i32``, 4.1+] and the items. Only rigid bodies have items here, each
        ``id i32, x y z f32, qx qy qz qw f32, mean_marker_error f32, params i16`` (bit 0: tracked).
        Suffix: ``timecode u32, timecode_sub u32, timestamp f64`` (seconds),
        ``stamp_camera_mid_exposure u64, stamp_data_received u64, stamp_transmit u64`` (3.0+, in
        ticks of the server's high-resolution clock), ``precision_timestamp_secs u32,
        precision_timestamp_fractional_secs u32`` (4.x; the fraction in units of 2^-32 s),
        ``params i16``.
    server info (message 1, the reply to a connect/ping, message 0)
        ``name char[256], server_version u8[4], natnet_version u8[4]``, and from 3.0 on the rest
        of the SDK's ``sSender_Server``: ``high_res_clock_frequency u64, data_port u16,
        is_multicast u8, multicast_group u8[4]``.
    model definitions (message 5, the reply to message 4)
        ``count i32``, then per rigid body ``type i32 = 1`` [``byte_count i32``, 4.1+], ``name``
        (NUL-terminated), ``id i32, parent_id i32, offset x y z f32``, ``marker_count i32 = 0``
        (3.0+).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        data_port: int = DEFAULT_DATA_PORT,
        command_port: int = DEFAULT_COMMAND_PORT,
        version: tuple[int, int] = DEFAULT_VERSION,
        unicast: bool = False,
    ) -> None:
        if tuple(version) not in SUPPORTED_VERSIONS:
            raise PneumaError(f"unsupported NatNet bitstream {version}: expected one of {SUPPORTED_VERSIONS}")
        self.host = host
        self.data_port = free_udp_port(host) if int(data_port) == 0 else int(data_port)
        if not 0 < self.data_port < 65536:
            raise PneumaError(f"NatNet data port {data_port}: expected 1-65535, or 0 for a free one")
        self.version = (int(version[0]), int(version[1]))
        self.unicast = unicast
        self._data_dest = (host, self.data_port)
        self._subscribers: dict[tuple[str, int], float] = {}
        self._last_frame: bytes | None = None
        self._ids: tuple[int, ...] = tuple(RIGID_BODY_NAMES)
        self.frames_sent = 0
        self.send_errors = 0
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._cmd.bind((host, int(command_port)))
        except OSError as e:
            self._cmd.close()
            raise PneumaError(
                f"cannot open the NatNet command port {host}:{command_port} ({e.strerror}); "
                "choose another port, or 0 for any free one"
            ) from e
        self._cmd.setblocking(False)
        self.command_port = self._cmd.getsockname()[1]
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data.setblocking(False)

    @property
    def endpoint(self) -> NatNetEndpoint:
        return NatNetEndpoint(self.host, self.data_port, self.command_port, self.version)

    @property
    def url(self) -> str:
        return self.endpoint.url

    def fileno(self) -> int:
        """The command socket, for select()."""
        return self._cmd.fileno()

    def send_frame(self, packet: bytes) -> None:
        """Sends one frame-of-data packet to the data port (and to unicast subscribers)."""
        self._last_frame = packet
        self._sendto(packet, self._data_dest)
        if self._subscribers:
            now = time.monotonic()
            for addr, seen in list(self._subscribers.items()):
                if now - seen > _UNSUBSCRIBE_AFTER_S:
                    del self._subscribers[addr]
                elif addr != self._data_dest:
                    self._sendto(packet, addr)
        self.frames_sent += 1

    def _sendto(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self._data.sendto(packet, addr)
        except OSError:  # nobody listening, or the socket buffer is full: UDP drops, as on the wire
            self.send_errors += 1

    def service(self) -> None:
        """Answers every request waiting on the command port (never blocks)."""
        while True:
            try:
                packet, addr = self._cmd.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED from an earlier reply to a vanished client
                continue
            reply = self._handle(packet, addr)
            if reply is not None:
                try:
                    self._cmd.sendto(reply, addr)
                except OSError:
                    self.send_errors += 1

    def _handle(self, packet: bytes, addr: tuple[str, int]) -> bytes | None:
        if len(packet) < 4:
            return None
        message_id, _size = _HEADER.unpack_from(packet)
        body = packet[4:].split(b"\0", 1)[0].decode("utf-8", "replace")
        if message_id == NAT_CONNECT:
            if self.unicast:
                self._subscribers[addr] = time.monotonic()
            return encode_server_info(self.version, self.data_port)
        if message_id == NAT_KEEPALIVE:
            if self.unicast and addr in self._subscribers:
                self._subscribers[addr] = time.monotonic()
            return None
        if message_id == NAT_DISCONNECT:
            self._subscribers.pop(addr, None)
            return None
        if message_id == NAT_REQUEST_MODELDEF:
            return encode_model_definitions(self._ids, self.version)
        if message_id == NAT_REQUEST_FRAMEOFDATA:
            return self._last_frame
        if message_id == NAT_REQUEST:
            return self._command(body)
        return _HEADER.pack(NAT_UNRECOGNIZED_REQUEST, 0)

    def _command(self, command: str) -> bytes:
        name, _, arg = command.partition(",")
        if name == "Bitstream":
            if not arg:
                return _response(f"Bitstream,{self.version[0]}.{self.version[1]}".encode() + b"\0")
            try:
                self.version = parse_version(arg)
            except PneumaError:
                return _response(struct.pack("<i", -1))
            return _response(struct.pack("<i", 0))
        if name in _NO_OP_COMMANDS:
            return _response(struct.pack("<i", 0))
        return _HEADER.pack(NAT_UNRECOGNIZED_REQUEST, 0)

    def close(self) -> None:
        self._cmd.close()
        self._data.close()
