"""Closing a board's port while its reader thread waits in a read ends the thread quietly: no
traceback from the thread (pyserial's socket:// read selects on fd -1 once the socket is closed),
and a link that goes away on its own is still reported as lost."""

from __future__ import annotations

import queue
import socket
import threading
import time

import serial

from pneumarc.device import LinkLost, _Reader
from pneumarc.link import Link


def _port_and_peer() -> tuple[Link, socket.socket, socket.socket]:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = serial.serial_for_url(f"socket://127.0.0.1:{server.getsockname()[1]}", timeout=0.05)
    peer, _ = server.accept()
    return Link(port), peer, server


def _run(close_from_host: bool, rounds: int = 20) -> tuple[list[BaseException], list[object]]:
    escaped: list[BaseException] = []
    previous = threading.excepthook
    threading.excepthook = lambda args: escaped.append(args.exc_value)
    lost: list[object] = []
    try:
        for _ in range(rounds):
            link, peer, server = _port_and_peer()
            out: queue.Queue = queue.Queue()
            reader = _Reader(link.port, link.frames, out)
            if close_from_host:
                # Device.close() closes the port under the reader. Inside pyserial's close there is a
                # moment when the socket is closed but still the port's: the reader's next read then
                # selects on fd -1. Closing the socket before the reader starts puts it there every time.
                link.port._socket.close()
                reader.start()
                time.sleep(0.05)
                reader.stop.set()
                link.close()
            else:
                reader.start()
                time.sleep(0.02)  # the reader is inside a read now
                peer.close()  # the other end goes away
                time.sleep(0.1)
                reader.stop.set()
                link.close()
            reader.join(timeout=2.0)
            assert not reader.is_alive()
            while not out.empty():
                lost.append(out.get()[1])
            peer.close()
            server.close()
    finally:
        threading.excepthook = previous
    return escaped, lost


def test_closing_the_port_under_the_reader_raises_nothing_from_the_thread() -> None:
    escaped, _ = _run(close_from_host=True, rounds=5)
    assert escaped == []


def test_a_peer_that_goes_away_is_a_lost_link_not_a_traceback() -> None:
    escaped, lost = _run(close_from_host=False, rounds=3)
    assert escaped == []
    assert any(isinstance(x, LinkLost) for x in lost)
