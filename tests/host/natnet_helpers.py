"""NatNet packets built byte by byte from the published layout, a fake Motive server made of one
UDP socket, whether this machine delivers multicast on the loopback interface, and a virtual rig
streaming NatNet (:func:`rig`, :func:`run_waveform`): helpers of the NatNet tests, with no tests
of their own.

The layout is the one the NatNet SDK 4.1 documents in its sample clients (the C++
``PacketClient.cpp``, and the Python ``NatNetClient.py``: ``__unpack_mocap_data`` and the
functions it calls, ``send_request``) and in ``NatNetTypes.h`` (``sSender``,
``sSender_Server``). Little-endian throughout; a message is ``id u16, payload_bytes u16,
payload``; Motive ends a frame with a 4-byte end-of-data tag (``PacketClient.cpp`` reads it,
the Python client does not). What changed between the bitstreams:

- 3.0: three u64 stamps after the timestamp; rigid-body marker lists leave the frame and move to
  the model definitions; labeled markers gain a residual f32;
- 4.0: rigid-body descriptions name their markers;
- 4.1: every section of a frame, and every data set of the model definitions, carries its byte
  count after its count; an asset section follows the skeletons; the precision timestamp (u32
  seconds, u32 fraction of 2^-32 s) comes before the parameters (``PacketClient.cpp``: "NatNet
  4.1 and later"; the Python client reads it from 4.0 on, against its own comment).
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pytest

from pneumarc.link import Link
from pneumarc.mocap.natnet_client import NatNetClient
from pneumarc.sim.natnet_server import free_udp_port
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig
from sim_helpers import read_until, start_circular, telemetry_until

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1)]
GROUP = "239.255.42.99"


# --- the published layout ---------------------------------------------------------------------


def cstr(text: str) -> bytes:
    return text.encode() + b"\0"


def message(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def section(items: Sequence[bytes], v: tuple[int, int]) -> bytes:
    """A frame section: count i32, [byte count i32 from 4.1], the items."""
    body = b"".join(items)
    return struct.pack("<i", len(items)) + (struct.pack("<i", len(body)) if v >= (4, 1) else b"") + body


@dataclass(frozen=True)
class Body:
    id: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    tracked: bool = True
    error: float = 0.0005

    def pack(self) -> bytes:  # 3.x/4.x: id, pos, quat, mean marker error, params (bit 0: tracking valid)
        return struct.pack("<i3f4ffh", self.id, *self.position, *self.orientation, self.error, int(self.tracked))


def labeled_marker(v: tuple[int, int], marker_id: int, pos: tuple[float, float, float]) -> bytes:
    out = struct.pack("<i3ff", marker_id, *pos, 0.014) + struct.pack("<h", 0)  # size, params (2.6+)
    return out + (struct.pack("<f", 0.0002) if v[0] >= 3 else b"")  # residual (3.0+)


def frame_packet(
    v: tuple[int, int],
    frame_number: int,
    bodies: Sequence[Body],
    timestamp: float,
    stamps: tuple[int, int, int] = (0, 0, 0),
    precision: tuple[int, int] = (0, 0),
    params: int = 0,
    extras: bool = True,
    end_tag: bool = False,
) -> bytes:
    """Message 7. With ``extras``, every other section has items too: a marker set, a legacy
    marker, a skeleton with a rigid body of its own (id 1001), an asset (4.1), a labeled
    marker, a force plate and a device. ``end_tag`` appends Motive's end-of-data tag."""
    out = struct.pack("<i", frame_number)
    ms = cstr("arm") + struct.pack("<i", 2) + struct.pack("<3f", 0.1, 0.2, 0.3) + struct.pack("<3f", 0.4, 0.5, 0.6)
    out += section([ms] if extras else [], v)
    out += section([struct.pack("<3f", 7.0, 8.0, 9.0)] if extras else [], v)  # legacy "other" markers
    out += section([b.pack() for b in bodies], v)
    skel = struct.pack("<ii", 77, 1) + Body(1001, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0)).pack()
    out += section([skel] if extras else [], v)
    if v >= (4, 1):  # assets: id, rigid bodies (id, pos, quat, error, params), markers (id, pos, size, params,
        # residual)
        asset = (
            struct.pack("<ii", 5, 1)
            + struct.pack("<i3f4ffh", 2001, 1, 1, 1, 0, 0, 0, 1, 0.0, 1)
            + struct.pack("<i", 1)
            + struct.pack("<i3ffhf", 3001, 2, 2, 2, 0.01, 0, 0.0)
        )
        out += section([asset] if extras else [], v)
    out += section([labeled_marker(v, (1 << 16) | 5, (1.5, 2.5, 3.5))] if extras else [], v)
    plate = struct.pack("<ii", 7, 1) + struct.pack("<i2f", 2, 0.5, 0.25)  # id, channels; frames, values
    out += section([plate] if extras else [], v)
    device = struct.pack("<ii", 8, 2) + struct.pack("<i1f", 1, 3.0) + struct.pack("<i1f", 1, 4.0)
    out += section([device] if extras else [], v)
    out += struct.pack("<IId", 0x01020304, 5, timestamp)  # SMPTE timecode, subframe, timestamp (2.7+: f64)
    if v[0] >= 3:
        out += struct.pack("<QQQ", *stamps)  # mid-exposure, data received, transmit
    if v >= (4, 1):
        out += struct.pack("<II", *precision)
    out += struct.pack("<h", params)  # bit 0 recording, bit 1 tracked models changed
    if end_tag:
        out += struct.pack("<i", 0)
    return message(7, out)


def server_info_packet(
    v: tuple[int, int], clock_hz: int = 10_000_000, data_port: int = 1511, group: str | None = None
) -> bytes:
    """Message 1: sSender (name[256], app version u8[4], NatNet version u8[4]); from 3.0 the rest
    of sSender_Server: clock frequency u64, data port u16, is multicast u8, group u8[4]."""
    payload = b"Motive".ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes((v[0], v[1], 0, 0))
    if v[0] >= 3:
        payload += struct.pack("<QHB", clock_hz, data_port, group is not None)
        payload += socket.inet_aton(group) if group else bytes(4)
    return message(1, payload)


def model_definitions_packet(v: tuple[int, int], bodies: Sequence[tuple[int, str]], marker_set: bool = True) -> bytes:
    """Message 5: count, then data sets: type i32 [byte count i32, 4.1+]. Marker set (type 0):
    name, count, marker names. Rigid body (type 1): name, id, parent id, offset 3f; from 3.0
    marker count, offsets 3f each, active labels i32 each; from 4.0 marker names."""
    sets = []
    if marker_set:
        sets.append((0, cstr("arm") + struct.pack("<i", 2) + cstr("arm_1") + cstr("arm_2")))
    for rb_id, name in bodies:
        desc = cstr(name) + struct.pack("<ii3f", rb_id, -1, 0.0, 0.01, 0.0)
        if v[0] >= 3:
            desc += struct.pack("<i", 2) + struct.pack("<3f3f", 0.01, 0, 0, -0.01, 0, 0) + struct.pack("<ii", 0, 0)
            if v[0] >= 4:
                desc += cstr(f"{name}_m1") + cstr(f"{name}_m2")
        sets.append((1, desc))
    out = struct.pack("<i", len(sets))
    for kind, desc in sets:
        out += struct.pack("<i", kind) + (struct.pack("<i", len(desc)) if v >= (4, 1) else b"") + desc
    return message(5, out)


THREE = [(1, "RB 1"), (2, "RB 2"), (3, "RB 3")]
BODIES = [
    Body(1, (0.0, 0.676, 0.0), (0.0, 0.0, 0.0, 1.0)),
    Body(2, (0.0, 0.576, 0.0), (0.0, 0.0, 0.0, 1.0)),
    Body(3, (0.01, 0.25, -0.02), (0.0697565, 0.0, 0.0, 0.9975641), tracked=False),
]


def f32(x: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(np.float32(v)) for v in x)


# --- a fake server: one UDP socket that answers as Motive does -----------------------------------


@dataclass
class FakeServer:
    """Answers connect, model-definition and bitstream requests with packets built above, and
    sends frames to every client that connected (unicast) or to a multicast group."""

    version: tuple[int, int] = (4, 1)
    bodies: list[tuple[int, str]] = field(default_factory=lambda: list(THREE))
    accept_bitstream: bool = True
    answer: bool = True
    group: str | None = None
    clients: list[tuple[str, int]] = field(default_factory=list)
    requests: list[tuple[int, bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.group:
            self.out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            self.out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            try:
                packet, addr = self.sock.recvfrom(65536)
            except OSError:
                continue
            mid = struct.unpack_from("<H", packet)[0]
            self.requests.append((mid, packet[4:]))
            if not self.answer:
                continue
            reply = None
            if mid == 0:
                if addr not in self.clients:
                    self.clients.append(addr)
                reply = server_info_packet(self.version, clock_hz=1_000_000, group=self.group)
            elif mid == 4:
                reply = model_definitions_packet(self.version, self.bodies)
            elif mid == 2 and packet[4:].startswith(b"Bitstream,"):
                if self.accept_bitstream:
                    major, minor = packet[14:].split(b"\0")[0].split(b".")
                    self.version = (int(major), int(minor))
                reply = message(3, struct.pack("<i", 0 if self.accept_bitstream else -1))
            elif mid == 9 and addr in self.clients:
                self.clients.remove(addr)
            if reply is not None:
                self.sock.sendto(reply, addr)

    def count(self, message_id: int) -> int:
        return sum(1 for m, _ in self.requests if m == message_id)

    def send(self, packet: bytes, data_port: int | None = None) -> None:
        if self.group:
            self.out.sendto(packet, (self.group, data_port))
        for addr in list(self.clients):
            self.out.sendto(packet, addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()
        self.out.close()


@contextmanager
def fake_server(**kwargs) -> Iterator[FakeServer]:
    server = FakeServer(**kwargs)
    try:
        yield server
    finally:
        server.close()


def unicast_url(server: FakeServer, bitstream: str | None = None) -> str:
    url = f"natnet://127.0.0.1:{free_udp_port()}?command_port={server.port}"
    return url + (f"&bitstream={bitstream}" if bitstream else "")


def wait_frames(client: NatNetClient, n: int, limit_s: float = 5.0) -> list:
    frames: list = []
    deadline = time.monotonic() + limit_s
    while len(frames) < n and time.monotonic() < deadline:
        f = client.get(timeout=0.05)
        if f is not None:
            frames.append(f)
    return frames


def stamped_frame(v: tuple[int, int], k: int, bodies: Sequence[Body] = BODIES) -> bytes:
    t = 100.0 + k / 100
    us = round(t * 1e6)
    return frame_packet(v, k, bodies, t, stamps=(us, us + 2000, us + 5000), precision=(100, 0), end_tag=k % 2 == 1)


def loopback_multicast_works() -> bool:
    port = free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        rx.bind((GROUP, port))
        mreq = socket.inet_aton(GROUP) + socket.inet_aton("127.0.0.1")
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        tx.sendto(b"probe", (GROUP, port))
        return bool(select.select([rx], [], [], 1.0)[0])
    except OSError:
        return False
    finally:
        rx.close()
        tx.close()


needs_multicast = pytest.mark.skipif(
    not loopback_multicast_works(), reason="this machine does not deliver multicast on the loopback interface"
)


# --- the virtual rig's NatNet stream ----------------------------------------------------------


OFFSET_S = 500.0


class Rig:
    """A started rig whose mocap options default to a free data port, any command port and
    ``OFFSET_S``; :meth:`stop` stops it (the mocap stream with it)."""

    def __init__(self, native: list[str], **mocap) -> None:
        self.records: list[StepRecord] = []
        options = MocapOptions(**{"data_port": free_udp_port(), "command_port": 0, "clock_offset_s": OFFSET_S, **mocap})
        self.rig = VirtualRig(
            "native",
            "sealed",
            2.0,
            seed=5,
            command=native,
            mocap=options,
            on_step=self.records.append,
            log=lambda _line: None,
            pin_cpu=False,
        )
        self.rig.start()
        self._running = True

    def stop(self) -> None:
        if self._running:
            self._running = False
            self.rig.close()


@contextmanager
def rig(native: list[str], **mocap) -> Iterator[Rig]:
    r = Rig(native, **mocap)
    try:
        yield r
    finally:
        r.stop()


def run_waveform(r: Rig, until_s: float = 2.1) -> None:
    """Connects to the board, starts the circular waveform, reads telemetry to ``until_s`` and
    stops the rig: with no serial client it would stream on at real time."""
    with Link.open(r.rig.serial_url, timeout=0.5) as link:
        read_until(link, lambda f: f.type == "info", limit_s=10)
        start_circular(link)
        t = 0.3
        while t <= until_s:
            read_until(link, telemetry_until(t))
            link.commands.send("ping")
            t += 0.3
    r.stop()
