"""``host sim`` as a user runs it: --help, one-line errors for bad input, and a run that prints
its two endpoints, streams, writes a Motive CSV and stops cleanly on SIGTERM."""

from __future__ import annotations

import signal
import time

import pytest

from pneumarc.cli import main
from pneumarc.sim.spawn import host_sim
from sim_helpers import decode_natnet_frame, free_udp_socket


def test_help_lists_the_choices(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["sim", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for word in (
        "--backend",
        "{native,avr}",
        "{sealed,coupled}",
        "--p0",
        "--natnet-version",
        "--motive-csv",
        "--nack",
        "--bench",
        "--speed X",
        "the same as --speed 1",
    ):
        assert word in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sim", "--topology", "manifold"], "invalid choice: 'manifold' (choose from 'sealed', 'coupled')"),
        (["sim", "--backend", "uno"], "invalid choice: 'uno' (choose from 'native', 'avr')"),
    ],
)
def test_unknown_choices_are_refused_by_argparse(capsys, argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sim", "--p0", "4"], "outside the twin's calibrated range 1-3 psi"),
        (["sim", "--p0", "2", "--mocap-hz", "30"], "must divide the 100 Hz step rate"),
        (["sim", "--p0", "2", "--natnet-version", "2"], "unsupported NatNet bitstream"),
        (["sim", "--p0", "2", "--drop", "up:0.1"], "expected h2d (host to device) or d2h"),
        (["sim", "--p0", "2", "--corrupt", "d2h:2"], "probability per byte in 0..1"),
        (["sim", "--speed", "0"], "--speed 0 is out of range: expected a multiple of real time above 0 and finite"),
        (["sim", "--speed", "nan"], "--speed nan is out of range"),
        (["sim", "--speed", "-4"], "--speed -4 is out of range"),
        (["sim", "--speed", "2", "--realtime"], "--realtime is --speed 1: give one of them"),
    ],
)
def test_bad_input_is_one_line(capsys, argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1 and err.startswith("host sim: error: ")


def test_host_sim_prints_its_endpoints_and_stops_cleanly_on_sigterm(native: list[str], tmp_path) -> None:
    udp = free_udp_socket()
    csv_path = tmp_path / "take.csv"
    try:
        with host_sim(
            "--natnet-version",
            "3",
            "--motive-csv",
            str(csv_path),
            topology="coupled",
            p0_psi=1.5,
            mocap_port=udp.getsockname()[1],
        ) as sim:
            assert sim.serial_url.startswith("socket://127.0.0.1:")
            assert (
                sim.mocap_url
                == f"natnet://127.0.0.1:{udp.getsockname()[1]}?command_port="
                + sim.mocap_url.split("=")[1].split("&")[0]
                + "&bitstream=3.1"
            )
            time.sleep(0.5)
            udp.settimeout(2.0)
            packet = udp.recv(65536)
            assert decode_natnet_frame(packet, 3, 1)["bodies"].keys() == {1, 2, 3}
            sim.proc.send_signal(signal.SIGTERM)
            assert sim.proc.wait(timeout=10) == 0
            assert sim.proc.stdout is not None and sim.proc.stdout.read() == ""
    finally:
        udp.close()
    rows = csv_path.read_text().splitlines()
    assert rows[6].startswith("Frame,Time (Seconds),X,Y,Z,W") and len(rows) > 20


def test_mocap_port_0_streams_to_a_free_port_that_the_url_names(native: list[str]) -> None:
    import socket
    from urllib.parse import urlsplit

    with host_sim(mocap_port=0) as sim:
        port = urlsplit(sim.mocap_url).port
        assert port is not None and 0 < port < 65536, sim.mocap_url
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:  # a client can listen there
            udp.bind(("127.0.0.1", port))
            udp.settimeout(5.0)
            assert decode_natnet_frame(udp.recv(65536), 4, 1)["bodies"].keys() == {1, 2, 3}
    assert sim.returncode == 0, sim.returncode
