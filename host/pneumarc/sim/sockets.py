"""The virtual rig's sockets: the serial port's and the mocap stream's (``sim/README.md``).

:class:`SocketPoller` looks at them before a step or while the loop waits; :class:`Outbox` holds
what an unpaced rig sends them once every few steps.
"""

from __future__ import annotations

import select
import socket
from collections.abc import Callable

from pneumarc.sim.natnet_server import NatNetServer
from pneumarc.sim.serial_server import SerialServer

_POLL_IN = getattr(select, "POLLIN", 1)
_POLL_IN_OUT = _POLL_IN | getattr(select, "POLLOUT", 4)


class SocketPoller:
    """Services the serial server and the NatNet server; the client's bytes go to ``on_host_bytes``."""

    def __init__(
        self, serial: SerialServer, natnet: NatNetServer | None, on_host_bytes: Callable[[bytes], None]
    ) -> None:
        self.serial = serial
        self.natnet = natnet
        self._on_host_bytes = on_host_bytes
        # The sockets to check before each step, registered once (select() when waiting).
        self._poller = select.poll() if hasattr(select, "poll") else None
        self._natnet_fd = natnet.fileno() if natnet is not None else -1
        self._polled_client = (-1, 0)  # the serial descriptor (client or listener) and events the poller has
        if self._poller is not None and natnet is not None:
            self._poller.register(self._natnet_fd, _POLL_IN)

    def service(self, timeout: float) -> None:
        """Waits up to ``timeout`` for the sockets and services them."""
        if timeout <= 0.0 and self._poller is not None:
            self._service_now(self._poller)
            return
        natnet = self.natnet
        rlist: list[socket.socket | NatNetServer] = list(self.serial.read_fds())
        if natnet is not None:
            rlist.append(natnet)
        try:
            readable, writable, _ = select.select(rlist, self.serial.write_fds(), [], timeout)
        except InterruptedError:
            return
        natnet_ready = False
        for ready in readable:
            if ready is natnet:
                natnet_ready = True
        if natnet_ready and natnet is not None:
            natnet.service()
        if writable or len(readable) > natnet_ready:
            data = self.serial.poll()
            if data:
                self._on_host_bytes(data)

    def _service_now(self, poller: select.poll) -> None:
        """:meth:`service` without waiting, as the loop calls it before every step: one poll(2) on
        descriptors registered once (the client's when it changes), not a select() of lists
        built anew each time."""
        serial = self.serial
        # One serial descriptor at a time: the client's, or the listener's while none is connected.
        fd = serial.client_fd if serial.client_fd >= 0 else serial.listen_fd
        events = _POLL_IN_OUT if serial.pending else _POLL_IN
        if (fd, events) != self._polled_client:
            old = self._polled_client[0]
            if old >= 0:
                try:
                    poller.unregister(old)
                except KeyError:
                    pass
            if fd >= 0:
                poller.register(fd, events)
            self._polled_client = (fd, events)
        if fd < 0:
            serial.poll()  # neither listening nor connected: it tries to listen again
        ready = poller.poll(0)
        if not ready:
            return
        natnet_ready = serial_ready = False
        for ready_fd, _ in ready:
            if ready_fd == self._natnet_fd:
                natnet_ready = True
            else:
                serial_ready = True
        if natnet_ready and self.natnet is not None:
            self.natnet.service()
        if serial_ready:
            data = serial.poll()
            if data:
                self._on_host_bytes(data)


class Outbox:
    """An unpaced rig's batch: the link's bytes of its steps, then their mocap packets."""

    def __init__(self, serial: SerialServer, natnet: NatNetServer | None) -> None:
        self.serial = serial
        self.natnet = natnet
        self.steps = 0  # steps in the batch
        self._uart = bytearray()
        self._frames: list[bytes] = []

    def add_uart(self, data: bytes) -> None:
        self._uart += data

    def add_frame(self, packet: bytes) -> None:
        self._frames.append(packet)

    def release(self) -> None:
        """Sends the batch: the link's bytes, then the mocap packets of its steps."""
        self.steps = 0
        if self._uart:
            self.serial.send(bytes(self._uart))
            self._uart.clear()
        if self._frames and self.natnet is not None:
            for packet in self._frames:
                self.natnet.send_frame(packet)
            self._frames.clear()
