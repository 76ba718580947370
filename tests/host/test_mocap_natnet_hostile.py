"""pneumarc's NatNet decoder and client against malformed datagrams: each is refused with one
line naming what is wrong, in work bounded by its length, and the client counts it, skips it,
keeps delivering the good frames that follow and closes within a second.

Packets are built byte by byte from the published layout by the builders of
``natnet_helpers.py``; the byte offsets written here come from that layout.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections.abc import Callable

import pytest

from natnet_helpers import (
    BODIES,
    THREE,
    VERSIONS,
    fake_server,
    frame_packet,
    message,
    model_definitions_packet,
    server_info_packet,
    stamped_frame,
    unicast_url,
    wait_frames,
)
from pneumarc.errors import PneumaError
from pneumarc.mocap import natnet_bitstream as nb
from pneumarc.mocap import natnet_decode as nd
from pneumarc.mocap.natnet_client import NatNetClient
from pneumarc.sim.natnet_server import free_udp_port

IDS = [f"{a}.{b}" for a, b in VERSIONS]
BIG = 0x7FFFFFFF


def payload_of(packet: bytes) -> bytes:
    return nd.split_packet(packet)[1]


def rigid_body_count_at(v: tuple[int, int]) -> int:
    """Byte offset of the rigid-body count in a frame payload with empty marker sections:
    frame number, marker sets (count [, byte count]), legacy markers (count [, byte count])."""
    per_section = 8 if v >= (4, 1) else 4
    return 4 + 2 * per_section


def with_i32(payload: bytes, at: int, value: int) -> bytes:
    out = bytearray(payload)
    struct.pack_into("<i", out, at, value)
    return bytes(out)


def refused(decode: Callable[[], object]) -> nd.NatNetDecodeError:
    with pytest.raises(nd.NatNetDecodeError) as e:
        decode()
    assert "\n" not in str(e.value)
    return e.value


# --- the decoder ------------------------------------------------------------------------------


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_the_issues_8_byte_payload_is_refused_before_any_loop(v: tuple[int, int]) -> None:
    payload = struct.pack("<ii", 1, BIG)  # frame 1, then a marker-set count of 2^31 - 1
    e = refused(lambda: nd.decode_frame(payload, v, 1_000_000))
    assert str(e) == (
        f"frame of data does not decode as NatNet {v[0]}.{v[1]}: marker set count 2147483647 "
        f"at byte 4 needs at least {BIG * 5} bytes, 0 remain"
    )
    assert e.steps <= len(payload)


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
@pytest.mark.parametrize(
    "value", [BIG, 1 << 20, 4, -1, -(1 << 31)], ids=["2^31-1", "2^20", "one-too-many", "-1", "-2^31"]
)
def test_a_rigid_body_count_beyond_the_bytes_is_refused(v: tuple[int, int], value: int) -> None:
    payload = payload_of(frame_packet(v, 7, BODIES, 1.0, extras=False))  # 3 bodies
    assert struct.unpack_from("<i", payload, rigid_body_count_at(v))[0] == 3
    bad = with_i32(payload, rigid_body_count_at(v), value)
    e = refused(lambda: nd.decode_frame(bad, v, 1_000_000))
    at = rigid_body_count_at(v)
    if value < 0:
        assert f"rigid body count {value} at byte {at} is negative" in str(e)
    elif v >= (4, 1) and value * 38 <= len(bad) - at - 4:  # fits the datagram, not the section's byte count
        assert f"rigid body count {value} needs at least {value * 38} bytes; the section's byte count says 114" in str(
            e
        )
    elif value * 38 > len(bad) - at - 4:
        assert f"rigid body count {value} at byte {at} needs at least {value * 38} bytes" in str(e)
    else:  # 4 bodies' worth of bytes remain, but then the suffix is missing
        assert "needs" in str(e)
    assert e.steps <= len(bad)


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_every_truncation_of_a_frame_is_refused_never_a_timestamp_of_minus_one(v: tuple[int, int]) -> None:
    payload = payload_of(frame_packet(v, 9, BODIES, 12.5, params=0x02))
    nd.decode_frame(payload, v, 1_000_000)  # whole, it decodes
    for cut in range(len(payload)):
        e = refused(lambda cut=cut: nd.decode_frame(payload[:cut], v, 1_000_000))
        assert e.steps <= cut


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_every_truncation_of_model_definitions_is_refused_never_empty(v: tuple[int, int]) -> None:
    payload = payload_of(model_definitions_packet(v, [(1, "top"), (3, "tip")]))
    assert nd.decode_model_definitions(payload, v) == {1: "top", 3: "tip"}
    for cut in range(len(payload)):
        e = refused(lambda cut=cut: nd.decode_model_definitions(payload[:cut], v))
        assert e.steps <= cut


# The bodies' block starts at byte 28 (frame number, two empty sections of 8 bytes, count, byte count).
@pytest.mark.parametrize(
    ("delta", "why"),
    [
        (1, "the rigid body block ends at byte 142; its byte count says at byte 143"),
        (-1, "rigid body count 3 needs at least 114 bytes; the section's byte count says 113"),
        (10_000, "rigid body byte count 10114 at byte 24"),
    ],
)
def test_a_41_byte_count_that_is_not_its_sections_length_is_refused(delta: int, why: str) -> None:
    payload = payload_of(frame_packet((4, 1), 1, BODIES, 1.0, extras=False))
    at = rigid_body_count_at((4, 1)) + 4
    assert struct.unpack_from("<i", payload, at)[0] == 3 * 38
    e = refused(lambda: nd.decode_frame(with_i32(payload, at, 3 * 38 + delta), (4, 1), None))
    assert why in str(e)


def test_model_definitions_of_an_unknown_data_set_type() -> None:
    """Before 4.1 nothing says where an unknown data set ends: refused. In 4.1 its byte count does."""
    for v in [(3, 0), (3, 1), (4, 0), (4, 1)]:
        sized = v >= (4, 1)
        good = payload_of(model_definitions_packet(v, [(4, "wand")], marker_set=False))
        unknown = struct.pack("<i", 9) + (struct.pack("<i", 3) if sized else b"") + b"xyz"
        payload = struct.pack("<i", 2) + good[4:] + unknown
        if sized:
            assert nd.decode_model_definitions(payload, v) == {4: "wand"}
        else:
            e = refused(lambda payload=payload, v=v: nd.decode_model_definitions(payload, v))
            assert "data set type 9 at byte" in str(e) and "is not one of NatNet's (0-6)" in str(e)


@pytest.mark.parametrize(
    ("packet", "why"),
    [
        (b"", "NatNet packet of 0 bytes: expected at least the 4-byte header"),
        (b"\x07\x00\x10", "NatNet packet of 3 bytes"),
        (struct.pack("<HH", 7, 100) + bytes(8), "NatNet message 7 says 100 bytes of payload, the datagram has 8"),
    ],
)
def test_a_datagram_shorter_than_its_header_says_is_refused(packet: bytes, why: str) -> None:
    e = refused(lambda: nd.split_packet(packet))
    assert str(e).startswith(why)


def test_a_truncated_server_info_is_refused() -> None:
    payload = payload_of(server_info_packet((4, 1)))
    assert nd.decode_server_info(payload).clock_hz == 10_000_000
    e = refused(lambda: nd.decode_server_info(payload[:-1]))
    assert str(e) == "server info of NatNet 4.1 of 278 bytes: expected at least 279 (sSender_Server)"
    e = refused(lambda: nd.decode_server_info(payload[:100]))
    assert str(e) == "server info of 100 bytes: expected at least 264"


def test_a_bitstream_this_decoder_does_not_read_is_refused() -> None:
    payload = payload_of(frame_packet((3, 1), 1, BODIES, 1.0))
    e = refused(lambda: nd.decode_frame(payload, (2, 9), None))
    assert str(e) == "frame of data does not decode as NatNet 2.9: this decoder reads bitstreams 3.0, 3.1, 4.0, 4.1"


def test_a_name_without_its_nul_is_refused() -> None:
    payload = payload_of(model_definitions_packet((3, 1), [(1, "top")], marker_set=False))
    cut = payload[: payload.index(b"top") + 3]  # the name runs to the end of the datagram
    e = refused(lambda: nd.decode_model_definitions(cut, (3, 1)))
    assert "rigid body name at byte 8 has no terminating NUL in the 3 bytes that remain" in str(e)


def test_nothing_is_printed_while_decoding_good_and_hostile_packets(capfd: pytest.CaptureFixture[str]) -> None:
    for v in VERSIONS:
        good = payload_of(frame_packet(v, 1, BODIES, 1.0, extras=False))
        defs = payload_of(model_definitions_packet(v, THREE))
        nd.decode_frame(good, v, 1_000_000)
        nd.decode_model_definitions(defs, v)
        for bad in (
            good[:-7],
            struct.pack("<ii", 1, BIG),
            with_i32(good, rigid_body_count_at(v), BIG),
            defs[:9],
            with_i32(defs, 0, BIG),
        ):
            with pytest.raises(nd.NatNetDecodeError):
                nd.decode_frame(bad, v, 1_000_000)
            with pytest.raises(nd.NatNetDecodeError):
                nd.decode_model_definitions(bad, v)
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")


# --- the client over loopback UDP -------------------------------------------------------------


def hostile_datagrams(v: tuple[int, int]) -> list[tuple[bytes, str]]:
    """(datagram, a fragment of the reason the client must give for it)."""
    good = payload_of(frame_packet(v, 50, BODIES, 1.0))
    plain = payload_of(frame_packet(v, 50, BODIES, 1.0, extras=False))
    return [
        (message(7, struct.pack("<ii", 1, BIG)), "marker set count 2147483647 at byte 4"),
        (message(7, with_i32(plain, rigid_body_count_at(v), BIG)), "rigid body count 2147483647"),
        (message(7, good[:-9]), "frame of data does not decode"),
        (message(7, good + bytes(9)), f"read {len(good) - 0} of {len(good) + 9} bytes"),
        (message(5, struct.pack("<i", BIG)), "data set count 2147483647"),
        (b"\x07\x00", "NatNet packet of 2 bytes"),
        (struct.pack("<HH", 7, 4000) + bytes(10), "says 4000 bytes of payload, the datagram has 10"),
        (struct.pack("<HH", 0x4142, 4) + b"junk", "message id 16706, which NatNet does not define"),
        (bytes(range(256)) * 3, "NatNet message 256 says 770 bytes of payload, the datagram has 764"),
    ]


def wait_for(predicate: Callable[[], bool], limit_s: float = 5.0) -> bool:
    deadline = time.monotonic() + limit_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def timed_close(client: NatNetClient) -> float:
    started = time.monotonic()
    client.close()
    return time.monotonic() - started


@pytest.mark.parametrize("v", [(3, 1), (4, 1)], ids=["3.1", "4.1"])
def test_the_client_counts_hostile_datagrams_and_delivers_the_good_frames_after_them(v: tuple[int, int]) -> None:
    hostile = hostile_datagrams(v)
    with fake_server(version=v) as server:
        client = NatNetClient(unicast_url(server), bodies=(1, 3))
        try:
            assert (client.bad_datagrams, client.last_bad_datagram) == (0, None)
            server.send(stamped_frame(v, 0))
            got = wait_frames(client, 1)
            for k, (packet, why) in enumerate(hostile, start=1):
                server.send(packet)
                assert wait_for(lambda k=k: client.bad_datagrams == k), f"datagram {k} not counted"
                reason = client.last_bad_datagram
                assert reason is not None and "\n" not in reason
                assert why in reason, reason
                assert "from 127.0.0.1:" in reason
            for k in range(1, 5):
                server.send(stamped_frame(v, k))
            got += wait_frames(client, 4)
            client.check()
        finally:
            closing_s = timed_close(client)
    assert [f.frame_number for f in got] == [0, 1, 2, 3, 4]
    assert client.stats.frames == 5
    assert client.bad_datagrams == len(hostile)
    assert closing_s < 1.0


def test_a_flood_of_hostile_datagrams_among_good_frames_loses_no_good_frame() -> None:
    """A second of garbage at line rate to the data port, a frame every 0.1 s on the way the
    client follows: every frame arrives, get() never raises, close() is prompt."""
    with fake_server() as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        client = NatNetClient(unicast_url(server), bodies=(1,))
        try:
            data_port = ("127.0.0.1", client.url.data_port)
            flood = [p for p, _ in hostile_datagrams((4, 1))]
            server.send(stamped_frame((4, 1), 0))
            frames = wait_frames(client, 1)
            started = next_frame_s = time.monotonic()
            sent, k = 0, 1
            while time.monotonic() - started < 1.0:
                for p in flood:
                    attacker.sendto(p, data_port)
                    sent += 1
                if time.monotonic() >= next_frame_s:
                    server.send(stamped_frame((4, 1), k))
                    k += 1
                    next_frame_s += 0.1
                    frames += client.drain()
            server.send(stamped_frame((4, 1), k))
            frames += wait_frames(client, k + 1 - len(frames))
            assert wait_for(lambda: client.bad_datagrams > 0)
        finally:
            closing_s = timed_close(client)
    assert [f.frame_number for f in frames] == list(range(k + 1))
    assert closing_s < 1.0
    assert 0 < client.bad_datagrams <= sent


def test_close_returns_within_a_second_while_on_frame_blocks() -> None:
    release = threading.Event()
    entered = threading.Event()

    def blocked(_frame) -> None:
        entered.set()
        release.wait(10)

    try:
        with fake_server() as server:
            client = NatNetClient(unicast_url(server), on_frame=blocked)
            server.send(stamped_frame((4, 1), 0))
            assert entered.wait(5)
            assert timed_close(client) < 1.0
    finally:
        release.set()


class ScriptedServer:
    """Answers connect with a server info, and the model-definition requests with ``replies`` in
    turn (the last one from then on): a server whose first answers are malformed."""

    def __init__(self, v: tuple[int, int], replies: list[bytes]) -> None:
        self.v = v
        self.replies = list(replies)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            packet, addr = self.sock.recvfrom(65536)
            mid = struct.unpack_from("<H", packet)[0]
            if mid == 0:
                self.sock.sendto(server_info_packet(self.v, clock_hz=1_000_000), addr)
            elif mid == 4:
                reply = self.replies.pop(0) if len(self.replies) > 1 else self.replies[0]
                self.sock.sendto(reply, addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def test_a_malformed_answer_while_opening_is_counted_and_asked_again() -> None:
    good = model_definitions_packet((4, 1), THREE)
    server = ScriptedServer((4, 1), [message(5, payload_of(good)[:-5]), good])
    try:
        with NatNetClient(f"natnet://127.0.0.1:{free_udp_port()}?command_port={server.port}", timeout_s=3.0) as client:
            assert client.rigid_bodies == dict(THREE)
            assert client.bad_datagrams == 1
            assert "model definitions does not decode as NatNet 4.1" in client.last_bad_datagram
    finally:
        server.close()


def test_a_server_that_only_answers_garbage_is_a_one_line_error_naming_it() -> None:
    server = ScriptedServer((4, 1), [message(5, struct.pack("<i", BIG))])
    try:
        with pytest.raises(PneumaError) as e:
            NatNetClient(f"natnet://127.0.0.1:{free_udp_port()}?command_port={server.port}", timeout_s=0.6)
    finally:
        server.close()
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith(f"no model definitions from the NatNet server at 127.0.0.1:{server.port} within 0.6 s")
    assert "the last bad datagram: model definitions does not decode as NatNet 4.1: data set count 2147483647" in text


def test_steps_are_counted_by_the_reader() -> None:
    """The fuzz run's work bound rests on the steps: a frame's are its bounded reads and bodies."""
    payload = payload_of(frame_packet((3, 1), 1, BODIES, 1.0, extras=False))
    data = nb.read_frame(payload, (3, 1))
    # frame number, 7 section counts (no assets before 4.1), 3 bodies, the suffix
    assert data.steps == 1 + 7 + 3 + 1
