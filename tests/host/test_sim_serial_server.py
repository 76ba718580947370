"""The virtual rig's serial port on its own (no board): one client at a time, and a client
that stops reading, on a clock the test turns by hand."""

from __future__ import annotations

import socket
import time

import pytest

from pneumarc.sim.serial_server import HUNG_AFTER_S, SerialServer


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def accepted(server: SerialServer, limit_s: float = 5.0) -> None:
    deadline = time.monotonic() + limit_s
    while not server.connected:
        assert time.monotonic() < deadline, "the server never accepted the client"
        server.poll()
        time.sleep(0.01)


def small_client(server: SerialServer) -> socket.socket:
    client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # no autotuning: the buffers fill soon
    client.connect((server.host, server.port))
    return client


def test_a_second_client_is_refused_and_the_port_listens_again_when_the_first_goes() -> None:
    server = SerialServer()
    try:
        first = socket.create_connection((server.host, server.port), timeout=5)
        accepted(server)
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((server.host, server.port), timeout=5).close()
        first.close()
        deadline = time.monotonic() + 5
        while server.connected:
            assert time.monotonic() < deadline
            server.poll()
        with socket.create_connection((server.host, server.port), timeout=5):
            accepted(server)
        assert server.connections == 2
    finally:
        server.close()


def test_a_client_that_reads_nothing_for_the_watchdog_timeout_is_hung_and_loses_the_overflow() -> None:
    clock = Clock()
    server = SerialServer(buffer_limit=1000, clock=clock)
    client = small_client(server)
    try:
        accepted(server)
        chunk = bytes(range(1, 201))
        sent = 0
        while not server.backlogged:  # kernel buffers, then ours, fill: a slow client so far
            server.send(chunk)
            sent += len(chunk)
            assert sent < 10_000_000
        assert not server.hung and server.unread_dropped == 0
        for _ in range(9):  # offered every 0.1 s, no byte taken, but not for a whole watchdog timeout
            clock.now += HUNG_AFTER_S * 0.1
            server.flush()
        server.send(chunk)
        assert not server.hung and server.unread_dropped == 0
        clock.now += HUNG_AFTER_S * 0.2
        server.flush()
        assert server.hung
        before = server.pending
        server.send(chunk)  # an overflowing USB-serial buffer: what does not fit is dropped
        assert server.pending <= before
        assert server.unread_dropped == len(chunk)
        client.setblocking(False)
        got = 0
        deadline = time.monotonic() + 5
        while server.pending and time.monotonic() < deadline:  # the client reads again: no longer hung
            try:
                got += len(client.recv(1 << 16))
            except BlockingIOError:
                pass
            server.flush()
        assert got > 0 and not server.hung
        server.send(chunk)
        assert server.unread_dropped == len(chunk)
    finally:
        client.close()
        server.close()


def test_a_pause_of_the_rig_itself_is_not_the_client_hanging() -> None:
    clock = Clock()
    server = SerialServer(buffer_limit=1000, clock=clock)
    client = small_client(server)
    try:
        accepted(server)
        while not server.backlogged:
            server.send(bytes(200))
        clock.now += 5 * HUNG_AFTER_S  # the rig did not run (a benchmark's replay, a debugger)
        server.flush()
        assert not server.hung
    finally:
        client.close()
        server.close()
