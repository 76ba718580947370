"""pneumarc.mocap's NatNet client against packets built byte by byte from the published layout
(natnet_helpers, which says where the layout comes from), and against a fake server made of one
UDP socket. Expected values are the ones written into the packets, never pneumarc's own output.
"""

from __future__ import annotations

import socket
import struct
import sys
import time

import numpy as np
import pytest

from natnet_helpers import (
    BODIES,
    GROUP,
    THREE,
    VERSIONS,
    f32,
    fake_server,
    frame_packet,
    model_definitions_packet,
    needs_multicast,
    server_info_packet,
    stamped_frame,
    unicast_url,
    wait_frames,
)
from pneumarc.errors import PneumaError
from pneumarc.mocap import natnet_decode
from pneumarc.mocap.natnet_client import NatNetClient
from pneumarc.mocap.natnet_url import parse_natnet_url
from pneumarc.sim.natnet_server import free_udp_port

# --- decoding ---------------------------------------------------------------------------------


@pytest.mark.parametrize("end_tag", [False, True], ids=["", "end-tag"])
@pytest.mark.parametrize("v", VERSIONS, ids=[f"{a}.{b}" for a, b in VERSIONS])
def test_frame_of_data_decodes_by_the_published_layout(v: tuple[int, int], end_tag: bool) -> None:
    clock = 10_000_000  # 10 MHz
    packet = frame_packet(
        v,
        4242,
        BODIES,
        1234.5625,
        stamps=(12_345_625_000, 12_345_630_000, 12_345_640_000),
        precision=(1234, 1 << 31),
        params=0x02,
        end_tag=end_tag,
    )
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
    info = natnet_decode.decode_server_info(
        natnet_decode.split_packet(server_info_packet(v, clock_hz=3_579_545, data_port=1600, group=GROUP))[1]
    )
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
    assert packet[4 + 265 : 4 + 269] == bytes((4, 1, 0, 0))
    assert natnet_decode.encode_request(2, "Bitstream,3.1") == struct.pack("<HH", 2, 14) + b"Bitstream,3.1\0"
    assert natnet_decode.encode_request(10) == struct.pack("<HH", 10, 0)


# --- the URL ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "want"),
    [
        (
            "natnet://127.0.0.1:1511?command_port=1510&bitstream=4.1",
            ("127.0.0.1", 1511, 1510, "127.0.0.1", (4, 1), False),
        ),
        (
            "natnet://127.0.0.1:40001?command_port=40002&bitstream=3.1",
            ("127.0.0.1", 40001, 40002, "127.0.0.1", (3, 1), False),
        ),
        ("natnet://192.168.0.10", ("192.168.0.10", 1511, 1510, "192.168.0.10", None, False)),
        ("natnet://192.168.0.10?bitstream=3", ("192.168.0.10", 1511, 1510, "192.168.0.10", (3, 1), False)),
        (
            "natnet://239.255.42.99:1511?server=192.168.0.10&command_port=1510",
            ("239.255.42.99", 1511, 1510, "192.168.0.10", None, True),
        ),
        (
            "natnet://239.255.42.99?server=127.0.0.1&bitstream=4",
            ("239.255.42.99", 1511, 1510, "127.0.0.1", (4, 1), True),
        ),
    ],
)
def test_mocap_urls(url: str, want: tuple) -> None:
    u = parse_natnet_url(url)
    assert (u.host, u.data_port, u.command_port, u.server, u.bitstream, u.multicast) == want
    assert parse_natnet_url(u.url) == u


def test_multicast_interface_defaults() -> None:
    assert parse_natnet_url("natnet://239.255.42.99?server=127.0.0.1").interface == "127.0.0.1"
    assert parse_natnet_url("natnet://239.255.42.99?server=192.168.0.10").interface == "0.0.0.0"
    assert (
        parse_natnet_url("natnet://239.255.42.99?server=192.168.0.10&interface=192.168.0.5").interface == "192.168.0.5"
    )


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("socket://127.0.0.1:1511", "not a natnet:// URL"),
        ("natnet://", "not a natnet:// URL"),
        ("natnet://127.0.0.1:99999", "Port out of range"),
        ("natnet://127.0.0.1:1511?command_port=abc", "command_port 'abc' is not a number"),
        ("natnet://127.0.0.1:1511?bitstream=2.9", "unsupported NatNet bitstream '2.9'"),
        ("natnet://127.0.0.1:1511?port=3", "unknown parameter 'port'"),
        ("natnet://239.255.42.99:1511", "server=HOST"),
        ("natnet://127.0.0.1?server=10.0.0.1", "server= is for a multicast GROUP"),
        ("natnet://239.255.42.99?server=127.0.0.1&interface=eth0", "interface 'eth0'"),
    ],
)
def test_a_bad_url_is_one_line_naming_both_forms(url: str, why: str) -> None:
    with pytest.raises(PneumaError) as e:
        parse_natnet_url(url)
    text = str(e.value)
    assert "\n" not in text and why in text
    assert "natnet://HOST[:DATA_PORT]" in text and "natnet://GROUP[:DATA_PORT]?server=HOST" in text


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
        with pytest.raises(
            PneumaError,
            match=rf"no server info from the NatNet server at 127.0.0.1:{server.port} "
            r"within 0.4 s",
        ):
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
    with (
        fake_server(version=(3, 1), accept_bitstream=False) as server,
        pytest.raises(PneumaError, match=r"streams bitstream 3.1 and refused 'Bitstream,4.1'"),
    ):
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
    with (
        fake_server() as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as to_data_port,
        NatNetClient(f"natnet://127.0.0.1:{port}?command_port={server.port}", bodies=(1,)) as client,
    ):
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
