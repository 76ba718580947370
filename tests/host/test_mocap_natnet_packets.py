"""pneumarc.mocap's NatNet client against packets built here, byte by byte, from the published
layout, and against a fake server made of one UDP socket.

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

Expected values are the ones written into the packets here, never pneumarc's own output.
"""

from __future__ import annotations

import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pytest

from pneumarc.errors import PneumaError
from pneumarc.mocap import natnet_decode
from pneumarc.mocap.natnet_client import NatNetClient
from pneumarc.mocap.natnet_url import parse_natnet_url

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


def frame_packet(v: tuple[int, int], frame_number: int, bodies: Sequence[Body], timestamp: float,
                 stamps: tuple[int, int, int] = (0, 0, 0), precision: tuple[int, int] = (0, 0),
                 params: int = 0, extras: bool = True, end_tag: bool = False) -> bytes:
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
        asset = (struct.pack("<ii", 5, 1) + struct.pack("<i3f4ffh", 2001, 1, 1, 1, 0, 0, 0, 1, 0.0, 1)
                 + struct.pack("<i", 1) + struct.pack("<i3ffhf", 3001, 2, 2, 2, 0.01, 0, 0.0))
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


def server_info_packet(v: tuple[int, int], clock_hz: int = 10_000_000, data_port: int = 1511,
                       group: str | None = None) -> bytes:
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


# --- decoding ---------------------------------------------------------------------------------


@pytest.mark.parametrize("end_tag", [False, True], ids=["", "end-tag"])
@pytest.mark.parametrize("v", VERSIONS, ids=[f"{a}.{b}" for a, b in VERSIONS])
def test_frame_of_data_decodes_by_the_published_layout(v: tuple[int, int], end_tag: bool) -> None:
    clock = 10_000_000  # 10 MHz
    packet = frame_packet(v, 4242, BODIES, 1234.5625, stamps=(12_345_625_000, 12_345_630_000, 12_345_640_000),
                          precision=(1234, 1 << 31), params=0x02, end_tag=end_tag)
    mid, payload = natnet_decode.split_packet(packet)
    assert mid == 7
    frame = natnet_decode.decode_frame(payload, v, clock, {1: "top", 3: "tip"}, host_rx_s=5.0)
    assert frame.frame_number == 4242
    assert sorted(frame.bodies) == [1, 2, 3], "the skeleton's and the asset's rigid bodies are not ours"
    assert frame.bodies[1].name == "top" and frame.bodies[2].name == "RB 2" and frame.bodies[3].name == "tip"
    for b in BODIES:
        got = frame.bodies[b.id]
        assert got.position == f32(b.position) and got.orientation == f32(b.orientation)
        assert got.tracked is b.tracked
    assert frame.timestamp_s == 1234.5625 and frame.host_rx_s == 5.0
    assert frame.models_changed
    if v[0] >= 3:
        assert frame.exposure_s == pytest.approx(1234.5625, abs=1e-9)
        assert frame.data_received_s == pytest.approx(1234.563, abs=1e-9)
        assert frame.transmit_s == pytest.approx(1234.564, abs=1e-9)
    if v >= (4, 1):
        assert frame.precision_s == 1234.5
    else:
        assert frame.precision_s is None


def test_without_a_clock_frequency_the_exposure_is_the_timestamp() -> None:
    packet = frame_packet((3, 1), 1, BODIES[:1], 50.25, stamps=(1, 2, 3))
    frame = natnet_decode.decode_frame(natnet_decode.split_packet(packet)[1], (3, 1), None)
    assert frame.exposure_s == 50.25
    assert frame.data_received_s is None and frame.transmit_s is None


@pytest.mark.parametrize(("built", "read"), [((3, 1), (4, 1)), ((4, 1), (3, 1)), ((4, 0), (4, 1)), ((4, 1), (4, 0))])
def test_a_frame_read_as_another_bitstream_is_an_error(built: tuple[int, int], read: tuple[int, int]) -> None:
    payload = natnet_decode.split_packet(frame_packet(built, 1, BODIES, 1.0))[1]
    with pytest.raises(natnet_decode.NatNetDecodeError, match=f"NatNet {read[0]}.{read[1]}"):
        natnet_decode.decode_frame(payload, read, 1_000_000)


def test_more_than_an_end_tag_after_the_parameters_is_an_error() -> None:
    payload = natnet_decode.split_packet(frame_packet((4, 1), 1, BODIES, 1.0, end_tag=True))[1]
    with pytest.raises(natnet_decode.NatNetDecodeError, match=r"read \d+ of \d+ bytes"):
        natnet_decode.decode_frame(payload + bytes(4), (4, 1), 1_000_000)


def test_a_truncated_packet_is_an_error() -> None:
    packet = frame_packet((4, 1), 1, BODIES, 1.0)
    with pytest.raises(natnet_decode.NatNetDecodeError, match="says"):
        natnet_decode.split_packet(packet[:-3])
    with pytest.raises(natnet_decode.NatNetDecodeError):
        natnet_decode.decode_frame(natnet_decode.split_packet(packet)[1][:-3], (4, 1), 1_000_000)


@pytest.mark.parametrize("v", VERSIONS, ids=[f"{a}.{b}" for a, b in VERSIONS])
def test_server_info_by_the_published_layout(v: tuple[int, int]) -> None:
    info = natnet_decode.decode_server_info(natnet_decode.split_packet(
        server_info_packet(v, clock_hz=3_579_545, data_port=1600, group=GROUP))[1])
    assert info.name == "Motive" and info.server_version == (3, 1, 0, 0)
    assert info.bitstream == v
    assert (info.clock_hz, info.data_port, info.multicast_group) == (3_579_545, 1600, GROUP)


def test_server_info_of_an_old_server_has_no_clock() -> None:
    info = natnet_decode.decode_server_info(natnet_decode.split_packet(server_info_packet((2, 10)))[1])
    assert info.bitstream == (2, 10) and info.clock_hz is None


@pytest.mark.parametrize("v", VERSIONS, ids=[f"{a}.{b}" for a, b in VERSIONS])
def test_model_definitions_by_the_published_layout(v: tuple[int, int]) -> None:
    packet = model_definitions_packet(v, [(1, "top"), (3, "tip"), (12, "wand")])
    names = natnet_decode.decode_model_definitions(natnet_decode.split_packet(packet)[1], v)
    assert names == {1: "top", 3: "tip", 12: "wand"}


def test_the_connect_request_is_the_sdks() -> None:
    packet = natnet_decode.encode_connect((4, 1))
    assert packet[:4] == struct.pack("<HH", 0, 271) and packet[4:8] == b"Ping"
    assert packet[4 + 265:4 + 269] == bytes((4, 1, 0, 0))
    assert natnet_decode.encode_request(2, "Bitstream,3.1") == struct.pack("<HH", 2, 14) + b"Bitstream,3.1\0"
    assert natnet_decode.encode_request(10) == struct.pack("<HH", 10, 0)


# --- the URL ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("url", "want"), [
    ("natnet://127.0.0.1:1511?command_port=1510&bitstream=4.1",
     ("127.0.0.1", 1511, 1510, "127.0.0.1", (4, 1), False)),
    ("natnet://127.0.0.1:40001?command_port=40002&bitstream=3.1",
     ("127.0.0.1", 40001, 40002, "127.0.0.1", (3, 1), False)),
    ("natnet://192.168.0.10", ("192.168.0.10", 1511, 1510, "192.168.0.10", None, False)),
    ("natnet://192.168.0.10?bitstream=3", ("192.168.0.10", 1511, 1510, "192.168.0.10", (3, 1), False)),
    ("natnet://239.255.42.99:1511?server=192.168.0.10&command_port=1510",
     ("239.255.42.99", 1511, 1510, "192.168.0.10", None, True)),
    ("natnet://239.255.42.99?server=127.0.0.1&bitstream=4",
     ("239.255.42.99", 1511, 1510, "127.0.0.1", (4, 1), True)),
])
def test_mocap_urls(url: str, want: tuple) -> None:
    u = parse_natnet_url(url)
    assert (u.host, u.data_port, u.command_port, u.server, u.bitstream, u.multicast) == want
    assert parse_natnet_url(u.url) == u


def test_multicast_interface_defaults() -> None:
    assert parse_natnet_url("natnet://239.255.42.99?server=127.0.0.1").interface == "127.0.0.1"
    assert parse_natnet_url("natnet://239.255.42.99?server=192.168.0.10").interface == "0.0.0.0"
    assert parse_natnet_url("natnet://239.255.42.99?server=192.168.0.10&interface=192.168.0.5").interface == \
        "192.168.0.5"


@pytest.mark.parametrize(("url", "why"), [
    ("socket://127.0.0.1:1511", "not a natnet:// URL"),
    ("natnet://", "not a natnet:// URL"),
    ("natnet://127.0.0.1:99999", "Port out of range"),
    ("natnet://127.0.0.1:1511?command_port=abc", "command_port 'abc' is not a number"),
    ("natnet://127.0.0.1:1511?bitstream=2.9", "unsupported NatNet bitstream '2.9'"),
    ("natnet://127.0.0.1:1511?port=3", "unknown parameter 'port'"),
    ("natnet://239.255.42.99:1511", "server=HOST"),
    ("natnet://127.0.0.1?server=10.0.0.1", "server= is for a multicast GROUP"),
    ("natnet://239.255.42.99?server=127.0.0.1&interface=eth0", "interface 'eth0'"),
])
def test_a_bad_url_is_one_line_naming_both_forms(url: str, why: str) -> None:
    with pytest.raises(PneumaError) as e:
        parse_natnet_url(url)
    text = str(e.value)
    assert "\n" not in text and why in text
    assert "natnet://HOST[:DATA_PORT]" in text and "natnet://GROUP[:DATA_PORT]?server=HOST" in text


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


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


# --- the client over UDP ----------------------------------------------------------------------


@pytest.mark.parametrize("v", [(3, 1), (4, 1)], ids=["3.1", "4.1"])
def test_unicast_frames_reach_the_command_socket(v: tuple[int, int]) -> None:
    with fake_server(version=v) as server, NatNetClient(unicast_url(server), bodies=("RB 3", 1)) as client:
        assert client.bitstream == v and client.server.clock_hz == 1_000_000
        assert client.rigid_bodies == dict(THREE) and client.selected == (3, 1)
        before = time.monotonic()
        for k in range(5):
            server.send(stamped_frame(v, k, [BODIES[0], BODIES[2]]))  # no RB 2 in these frames
        frames = wait_frames(client, 5)
        after = time.monotonic()
    assert [f.frame_number for f in frames] == [0, 1, 2, 3, 4]
    for k, f in enumerate(frames):
        assert list(f.bodies) == [3, 1], "the selection, in its order"
        assert f.bodies[1].name == "RB 1" and f.bodies[1].tracked
        assert f.bodies[3].position == f32(BODIES[2].position) and not f.bodies[3].tracked
        assert f.timestamp_s == 100.0 + k / 100
        assert f.exposure_s == pytest.approx(f.timestamp_s, abs=1e-6)
        assert f.transmit_s == pytest.approx(f.timestamp_s + 0.005, abs=1e-6)
        assert before <= f.host_rx_s <= after
    assert [f.host_rx_s for f in frames] == sorted(f.host_rx_s for f in frames)


def test_a_selected_body_missing_from_a_frame_is_untracked_with_no_pose() -> None:
    with fake_server() as server, NatNetClient(unicast_url(server), bodies=(2,)) as client:
        server.send(stamped_frame((4, 1), 0, [BODIES[0]]))
        (frame,) = wait_frames(client, 1)
    body = frame.bodies[2]
    assert body.name == "RB 2" and not body.tracked
    assert np.all(np.isnan(body.position)) and np.all(np.isnan(body.orientation))


def test_all_bodies_by_default() -> None:
    with fake_server(bodies=[(7, "wand"), (3, "tip")]) as server, NatNetClient(unicast_url(server)) as client:
        assert client.selected == (3, 7)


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


needs_multicast = pytest.mark.skipif(not loopback_multicast_works(),
                                     reason="this machine does not deliver multicast on the loopback interface")


@needs_multicast
@pytest.mark.parametrize("v", [(3, 1), (4, 1)], ids=["3.1", "4.1"])
def test_multicast_frames_arrive_on_the_group(v: tuple[int, int]) -> None:
    port = free_udp_port()
    with fake_server(version=v, group=GROUP) as server:
        url = f"natnet://{GROUP}:{port}?server=127.0.0.1&command_port={server.port}"
        with NatNetClient(url, bodies=("RB 1", "RB 3")) as client:
            assert client.server.multicast_group == GROUP
            server.clients.clear()  # multicast: frames to the group only
            for k in range(4):
                server.send(stamped_frame(v, k), port)
            frames = wait_frames(client, 4)
        assert server.count(10) == 0, "no keep-alives in multicast"
    assert [f.frame_number for f in frames] == [0, 1, 2, 3]
    assert frames[0].bodies[1].position == f32(BODIES[0].position)


def test_a_stream_without_the_named_body_is_a_one_line_error_soon() -> None:
    with fake_server() as server:
        started = time.monotonic()
        with pytest.raises(PneumaError) as e:
            NatNetClient(unicast_url(server), bodies=(1, "tip"), timeout_s=1.0)
        assert time.monotonic() - started < 1.0
    assert str(e.value) == "mocap stream has rigid bodies 1 (RB 1), 2 (RB 2), 3 (RB 3); no rigid body named 'tip'"


def test_a_stream_without_the_id_is_an_error() -> None:
    with fake_server() as server, pytest.raises(PneumaError, match=r"3 \(RB 3\); no rigid body with id 4$"):
        NatNetClient(unicast_url(server), bodies=(4,))


def test_two_bodies_of_one_name_must_be_selected_by_id() -> None:
    with fake_server(bodies=[(1, "arm"), (2, "arm")]) as server, pytest.raises(PneumaError, match="select them by id"):
        NatNetClient(unicast_url(server), bodies=("arm",))


def test_no_server_is_an_error_after_the_timeout() -> None:
    with fake_server(answer=False) as server:
        started = time.monotonic()
        with pytest.raises(PneumaError, match=rf"no server info from the NatNet server at 127.0.0.1:{server.port} "
                                              r"within 0.4 s"):
            NatNetClient(unicast_url(server), timeout_s=0.4)
        waited = time.monotonic() - started
        assert server.count(0) >= 2, "the connect request is sent again"
    assert 0.4 <= waited < 1.5


def test_the_client_asks_for_the_bitstream_of_its_url() -> None:
    with fake_server(version=(3, 1)) as server, NatNetClient(unicast_url(server, "4.1"), bodies=(1,)) as client:
        assert client.server.bitstream == (3, 1) and client.bitstream == (4, 1)
        assert (2, b"Bitstream,4.1\0") in server.requests
        server.send(stamped_frame((4, 1), 9))
        (frame,) = wait_frames(client, 1)
    assert frame.frame_number == 9 and frame.precision_s == 100.0


def test_a_refused_bitstream_is_an_error() -> None:
    with fake_server(version=(3, 1), accept_bitstream=False) as server, \
            pytest.raises(PneumaError, match=r"streams bitstream 3.1 and refused 'Bitstream,4.1'"):
        NatNetClient(unicast_url(server, "4.1"))


def test_frames_that_never_decode_become_an_error() -> None:
    with fake_server(version=(4, 1)) as server, NatNetClient(unicast_url(server)) as client:
        for k in range(25):
            server.send(stamped_frame((3, 1), k))  # the server lies about its bitstream
        deadline = time.monotonic() + 5
        while client.stats.decode_errors < 25 and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(PneumaError, match="did not decode as bitstream 4.1"):
            client.get(timeout=0.01)


def test_unicast_keeps_alive_and_says_goodbye() -> None:
    with fake_server() as server:
        with NatNetClient(unicast_url(server)):
            time.sleep(1.3)
        assert server.count(10) >= 1, "a keep-alive a second"
        deadline = time.monotonic() + 2
        while server.count(9) == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.count(9) == 1 and not server.clients


def test_close_is_prompt_with_no_frames() -> None:
    with fake_server() as server:
        client = NatNetClient(unicast_url(server))
        started = time.monotonic()
        client.close()
        client.close()
        assert time.monotonic() - started < 0.5


def test_frames_go_to_the_callback_and_its_error_comes_back() -> None:
    got = []

    def on_frame(frame) -> None:
        got.append(frame.frame_number)
        if frame.frame_number == 2:
            raise ValueError("consumer broke")

    with fake_server() as server, NatNetClient(unicast_url(server), on_frame=on_frame) as client:
        for k in range(5):
            server.send(stamped_frame((4, 1), k))
        deadline = time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        with pytest.raises(ValueError, match="consumer broke"):
            client.check()
    assert got == [0, 1, 2], "nothing after the callback failed"


def test_a_full_queue_drops_the_oldest() -> None:
    with fake_server() as server, NatNetClient(unicast_url(server), queue_size=3) as client:
        for k in range(6):
            server.send(stamped_frame((4, 1), k))
        deadline = time.monotonic() + 5
        while client.stats.frames < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [f.frame_number for f in client.drain()] == [3, 4, 5]
        assert client.stats.dropped == 3


def test_a_busy_data_port_is_an_error() -> None:
    with fake_server() as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        port = other.getsockname()[1]
        with pytest.raises(PneumaError, match=f"mocap data port 127.0.0.1:{port} is in use"):
            NatNetClient(f"natnet://127.0.0.1:{port}?command_port={server.port}")


@pytest.mark.skipif(sys.platform != "linux", reason="kernel receive stamps (SO_TIMESTAMPNS) are Linux's")
def test_receive_stamps_are_arrivals_even_when_the_receiver_is_held_up() -> None:
    stamps: list[float] = []

    def slow(frame) -> None:
        stamps.append(frame.host_rx_s)
        if frame.frame_number == 0:
            time.sleep(0.4)  # frames 1 and 2 arrive meanwhile and wait in the socket

    with fake_server() as server, NatNetClient(unicast_url(server), on_frame=slow) as client:
        sent = []
        for k in range(3):
            sent.append(time.monotonic())
            server.send(stamped_frame((4, 1), k))
            time.sleep(0.1)
        deadline = time.monotonic() + 5
        while len(stamps) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        client.check()
    assert len(stamps) == 3
    for s, t in zip(stamps, sent, strict=True):
        assert 0.0 <= s - t < 0.03, "stamped on arrival, not when the receiver got to it"


def test_frames_come_in_order_once_and_a_restart_is_followed() -> None:
    with fake_server() as server, NatNetClient(unicast_url(server), bodies=(1,)) as client:
        for k in (100, 101, 103, 102, 103, 104, 3, 4):  # 102 late, 103 twice, then the server restarts
            server.send(stamped_frame((4, 1), k))
            time.sleep(0.005)
        frames = wait_frames(client, 6)
        assert [f.frame_number for f in frames] == [100, 101, 103, 104, 3, 4]
        assert (client.stats.late, client.stats.duplicates) == (2, 0)


def test_frames_that_come_both_ways_are_taken_one_way() -> None:
    port = free_udp_port()
    with fake_server() as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as to_data_port, \
            NatNetClient(f"natnet://127.0.0.1:{port}?command_port={server.port}", bodies=(1,)) as client:
        server.send(stamped_frame((4, 1), 0))  # to the command socket: the way followed from now on
        wait_frames(client, 1)
        for k in (1, 2, 3):
            server.send(stamped_frame((4, 1), k))
            to_data_port.sendto(stamped_frame((4, 1), k), ("127.0.0.1", port))
        frames = wait_frames(client, 3)
        time.sleep(0.6)  # the command socket falls silent: the data port's frames are taken
        for k in (4, 5):
            to_data_port.sendto(stamped_frame((4, 1), k), ("127.0.0.1", port))
        frames += wait_frames(client, 2)
        assert [f.frame_number for f in frames] == [1, 2, 3, 4, 5]
        assert client.stats.duplicates == 3
