"""The firmware's UART as a TCP port, for ``serial.serial_for_url("socket://127.0.0.1:PORT")``.

One client at a time: a second connection while one is open is accepted and closed at once
(the client reads end-of-file), as a serial port that is already open refuses another user.
Everything is non-blocking. Bytes for the client wait in a buffer that :attr:`backlogged`
reports full at ``buffer_limit`` bytes: the rig then stops stepping, so simulated time only
advances while the client keeps reading. The kernel's socket buffers come on top of that
limit; the server keeps its own send buffer small.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

from pneumarc.errors import PneumaError

SEND_BUFFER_BYTES = 4096  # our socket's kernel send buffer (Linux doubles it)


class SerialServer:
    """A TCP listener on ``host:port`` (0 = any free port) for one serial client at a time.

    ``on_connect`` runs when a client connects, ``on_disconnect`` when it goes; ``log`` gets a
    line for each, and for refused extra clients.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        buffer_limit: int = 5760,
        on_connect: Callable[[], None] | None = None,
        on_disconnect: Callable[[], None] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.buffer_limit = buffer_limit
        self.on_connect = on_connect
        self.on_disconnect = on_disconnect
        self.log = log
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind((host, int(port)))
            self._listen.listen(1)
        except OSError as e:
            self._listen.close()
            raise PneumaError(
                f"cannot open the serial port's TCP socket on {host}:{port} ({e.strerror}); "
                "choose another port, or 0 for any free one"
            ) from e
        self._listen.setblocking(False)
        self.host, self.port = self._listen.getsockname()[:2]
        self._client: socket.socket | None = None
        self.client_fd = -1  # the client's file descriptor, -1 without a client (for poll)
        self._out = bytearray()
        self.connections = 0
        self.bytes_sent = 0

    @property
    def url(self) -> str:
        """The pyserial URL of this port."""
        return f"socket://{self.host}:{self.port}"

    @property
    def connected(self) -> bool:
        return self._client is not None

    @property
    def backlogged(self) -> bool:
        """The client is not keeping up: the buffer for it is full."""
        return len(self._out) >= self.buffer_limit

    @property
    def pending(self) -> int:
        return len(self._out)

    def fileno(self) -> int:
        """The listening socket's file descriptor (for poll; the client's is :attr:`client_fd`)."""
        return self._listen.fileno()

    def read_fds(self) -> list[socket.socket]:
        """Sockets to watch for reading (the listener and the client)."""
        return [self._listen] if self._client is None else [self._listen, self._client]

    def write_fds(self) -> list[socket.socket]:
        """The client, when bytes are waiting for it."""
        return [self._client] if self._client is not None and self._out else []

    def poll(self) -> bytes:
        """Accepts a waiting client, flushes what it can, returns what the client sent."""
        self._accept()
        if self._client is None:
            return b""
        received = bytearray()
        while self._client is not None:
            try:
                chunk = self._client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop("connection reset")
                break
            if not chunk:
                self._drop("closed by the client")
                break
            received += chunk
        self.flush()
        return bytes(received)

    def _accept(self) -> None:
        while True:
            try:
                conn, addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self._client is not None:
                conn.close()
                if self.log:
                    self.log(f"serial: refused a second client from {addr[0]}:{addr[1]} (one at a time)")
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            self._client = conn
            self.client_fd = conn.fileno()
            self._out.clear()
            self.connections += 1
            if self.log:
                self.log(f"serial: client {addr[0]}:{addr[1]} connected")
            if self.on_connect:
                self.on_connect()

    def send(self, data: bytes) -> None:
        """Queues device bytes for the client (dropped when no client is connected, like a UART
        with nothing listening) and sends what the socket takes now."""
        if self._client is None or not data:
            return
        if self._out:
            self._out += data
            self.flush()
            return
        try:  # nothing waiting: straight to the socket, keeping what it does not take
            n = self._client.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self._drop("connection reset")
            return
        self.bytes_sent += n
        if n < len(data):
            self._out += data[n:]

    def flush(self) -> None:
        if self._client is None or not self._out:
            return
        try:
            n = self._client.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop("connection reset")
            return
        del self._out[:n]
        self.bytes_sent += n

    def unplug(self) -> None:
        """Closes the client's connection, as a pulled USB cable does (the client sees EOF)."""
        self._drop("unplugged (fault injection)")

    def _drop(self, why: str) -> None:
        if self._client is None:
            return
        try:
            self._client.close()
        finally:
            self._client = None
            self.client_fd = -1
            self._out.clear()
        if self.log:
            self.log(f"serial: client gone ({why})")
        if self.on_disconnect:
            self.on_disconnect()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            self.client_fd = -1
        self._listen.close()
