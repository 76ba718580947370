"""pneumarc.mocap's NatNet client end to end against the virtual rig's NatNet server: the real
firmware on the native board, the twin moving the arm, frames over UDP on 127.0.0.1.

Expected poses come from the twin's own records (``StepRecord``: MuJoCo's Z-up frame, w, x, y, z)
turned here into Motive's default Y-up frame (x, z, -y; quaternion qx, qz, -qy, w), and times
from the rig's documented clocks (mocap time = simulated time + ``clock_offset_s``; the
server's high-resolution clock runs at 1 MHz). Every test skips, saying why, when
``make -C sim native`` cannot build the board.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time

import numpy as np
import pytest

from natnet_helpers import GROUP, OFFSET_S, needs_multicast, rig, run_waveform
from pneumarc.errors import PneumaError
from pneumarc.mocap.angle import series_bending_angle_deg
from pneumarc.mocap.frames import MocapFrame, MocapSeries
from pneumarc.mocap.natnet_client import NatNetClient
from pneumarc.sim.natnet_server import free_udp_port
from pneumarc.sim.rig import StepRecord


def drain_until_quiet(client: NatNetClient, quiet_s: float = 0.3) -> list[MocapFrame]:
    frames: list[MocapFrame] = []
    deadline = time.monotonic() + 30
    while (f := client.get(timeout=quiet_s)) is not None and time.monotonic() < deadline:
        frames.append(f)
    return frames


def check_against_the_twin(frames: list[MocapFrame], records: list[StepRecord], bitstream: tuple[int, int]) -> None:
    assert len(frames) > 150
    numbers = [f.frame_number for f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), "none lost, none twice"
    by_time = {r.sim_us: r for r in records}
    for f in frames:
        sim_us = round((f.timestamp_s - OFFSET_S) * 1e6)
        assert sim_us % 10_000 == 0
        assert f.exposure_s == pytest.approx(f.timestamp_s, abs=1e-9), "mid-exposure stamp: t_mocap in us of 1 MHz"
        assert f.transmit_s >= f.exposure_s and f.data_received_s == pytest.approx(f.exposure_s, abs=1e-9)
        if bitstream[0] >= 4:
            assert f.precision_s == pytest.approx(f.timestamp_s, abs=1e-6)
        else:
            assert f.precision_s is None
        record = by_time[sim_us]
        x, y, z = record.tip_pos
        w, qx, qy, qz = record.tip_quat
        tip = f.bodies[3]
        assert tip.name == "RB 3" and tip.tracked
        assert tip.position == pytest.approx((x, z, -y), abs=1e-6)
        assert tip.orientation == pytest.approx((qx, qz, -qy, w), abs=1e-6)
        assert f.bodies[1].orientation == (0.0, 0.0, 0.0, 1.0)
    rx = [f.host_rx_s for f in frames]
    assert rx == sorted(rx) and rx[-1] <= time.monotonic()
    # Eq. 3 with RB 1 at the identity is the angle of the twin's tip rotation.
    theta = series_bending_angle_deg(MocapSeries.from_frames(frames, (1, 3)), "RB 1", "RB 3")
    want = [
        math.degrees(2 * math.acos(min(1.0, abs(by_time[round((f.timestamp_s - OFFSET_S) * 1e6)].tip_quat[0]))))
        for f in frames
    ]
    np.testing.assert_allclose(theta, want, atol=1e-3)
    assert np.nanmax(theta) > 1.0, "the waveform bent the arm"


@pytest.mark.parametrize("bitstream", [(4, 1), (3, 1)], ids=["4.1", "3.1"])
def test_the_rigs_stream_as_it_prints_it(native: list[str], bitstream: tuple[int, int]) -> None:
    with rig(native, version=bitstream) as r:
        assert r.rig.mocap_url.endswith(f"bitstream={bitstream[0]}.{bitstream[1]}")
        with NatNetClient(r.rig.mocap_url, bodies=("RB 1", 3)) as client:
            assert client.server.name == "PneumaRC virtual rig" and client.server.clock_hz == 1_000_000
            assert client.rigid_bodies == {1: "RB 1", 2: "RB 2", 3: "RB 3"}
            run_waveform(r)
            frames = drain_until_quiet(client)
            assert client.stats.decode_errors == 0 and client.stats.dropped == 0
    assert all(list(f.bodies) == [1, 3] for f in frames)
    check_against_the_twin(frames, r.records, bitstream)


def test_the_rig_in_unicast_mode_sends_to_the_command_socket(native: list[str]) -> None:
    with rig(native, unicast=True, data_port=9) as r:  # the data port goes to the discard port
        url = r.rig.mocap_url.replace(":9?", f":{free_udp_port()}?")  # ... and the client listens elsewhere
        with NatNetClient(url, bodies=(1, 2, 3)) as client:
            run_waveform(r)
            frames = drain_until_quiet(client)
    check_against_the_twin(frames, r.records, (4, 1))


def test_frames_that_come_both_ways_are_delivered_once(native: list[str]) -> None:
    with rig(native, unicast=True) as r, NatNetClient(r.rig.mocap_url) as client:
        run_waveform(r, until_s=0.9)
        frames = drain_until_quiet(client)
        assert client.stats.duplicates > 50 and client.stats.late == 0
    numbers = [f.frame_number for f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), "each once, in order"


def test_the_client_switches_the_rig_to_its_bitstream(native: list[str]) -> None:
    with rig(native, version=(3, 1)) as r:
        url = r.rig.mocap_url.replace("bitstream=3.1", "bitstream=4.1")
        with NatNetClient(url, bodies=(1, 3)) as client:
            assert client.server.bitstream == (3, 1) and client.bitstream == (4, 1)
            assert r.rig.natnet.version == (4, 1)
            run_waveform(r)
            frames = drain_until_quiet(client)
    check_against_the_twin([f for f in frames if f.precision_s is not None], r.records, (4, 1))


def test_the_rig_has_no_body_named_tip(native: list[str]) -> None:
    with rig(native) as r, pytest.raises(PneumaError) as e:
        NatNetClient(r.rig.mocap_url, bodies=("tip",))
    assert str(e.value) == "mocap stream has rigid bodies 1 (RB 1), 2 (RB 2), 3 (RB 3); no rigid body named 'tip'"


@needs_multicast
def test_the_rigs_stream_multicast_by_a_relay(native: list[str]) -> None:
    """The rig's server sends to one address only (it binds its command port to the address it
    streams to), so a relay here copies its datagrams onto the group, as Motive would send them."""
    group_port = free_udp_port()
    stop = threading.Event()
    with rig(native) as r:
        inbox = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        inbox.bind(("127.0.0.1", r.rig.mocap.data_port))
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))

        def relay() -> None:
            while not stop.is_set():
                if select.select([inbox], [], [], 0.02)[0]:
                    out.sendto(inbox.recv(65536), (GROUP, group_port))

        thread = threading.Thread(target=relay, daemon=True)
        thread.start()
        try:
            url = (
                f"natnet://{GROUP}:{group_port}?server=127.0.0.1&command_port={r.rig.natnet.command_port}&bitstream=4.1"
            )
            with NatNetClient(url, bodies=("RB 1", "RB 3")) as client:
                run_waveform(r)
                frames = drain_until_quiet(client)
        finally:
            stop.set()
            thread.join()
            inbox.close()
            out.close()
    check_against_the_twin(frames, r.records, (4, 1))
