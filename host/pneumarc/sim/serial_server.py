"""The firmware's UART as a TCP port, for ``serial.serial_for_url("socket://127.0.0.1:PORT")``.

One client at a time, as a serial port opened exclusively: while a client is connected the
port does not listen, so a second one is refused at connect time (``host`` commands report
"port busy"); it listens again when the client goes. Everything is non-blocking.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from pneumarc.errors import PneumaError

SEND_BUFFER_BYTES = 4096  # our socket's kernel send buffer (Linux doubles it)
HUNG_AFTER_S = 1.0  # the firmware's host watchdog (host_timeout_ms, firmware_config.h), in wall time
_UNWATCHED_S = 0.25  # a pause longer than this between two tries to send is the rig's, not the client's


class SerialServer:
    """A TCP listener on ``host:port`` (0 = any free port) for one serial client at a time.

    ``on_connect`` runs when a client connects, ``on_disconnect`` when it goes; ``log`` gets a
    line for each, for a client found hung, and when the port cannot listen again.

    Bytes for the client wait in a buffer that :attr:`backlogged` reports full at
    ``buffer_limit`` bytes: the rig then stops stepping, so a slow client slows the simulation
    instead of losing data. A client that has taken no byte for ``hung_after_s`` of wall time
    while bytes wait is :attr:`hung`: the rig runs on, and what does not fit in the buffer is
    dropped and counted (:attr:`unread_dropped`), as an overflowing USB-serial buffer drops it.
    The kernel's socket buffers come on top of the limit; the server keeps its own send buffer small.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        buffer_limit: int = 5760,
        on_connect: Callable[[], None] | None = None,
        on_disconnect: Callable[[], None] | None = None,
        log: Callable[[str], None] | None = None,
        hung_after_s: float = HUNG_AFTER_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.buffer_limit = buffer_limit
        self.on_connect = on_connect
        self.on_disconnect = on_disconnect
        self.log = log
        self.hung_after_s = hung_after_s
        self.clock = clock
        self._listen: socket.socket | None = None
        try:
            self._listen = self._listener(host, int(port))
        except OSError as e:
            raise PneumaError(
                f"cannot open the serial port's TCP socket on {host}:{port} ({e.strerror}); "
                "choose another port, or 0 for any free one"
            ) from e
        self.host, self.port = self._listen.getsockname()[:2]
        self.listen_fd = self._listen.fileno()  # -1 while a client has the port (for poll)
        self._client: socket.socket | None = None
        self.client_fd = -1  # the client's file descriptor, -1 without a client (for poll)
        self._out = bytearray()
        self._waiting_since: float | None = None  # wall time since which bytes wait untaken
        self._last_try = 0.0  # wall time of the latest try to send them
        self._hung_logged = False
        self._relisten_failed = False
        self.connections = 0
        self.bytes_sent = 0
        self.unread_dropped = 0  # bytes dropped because a hung client read nothing
        self._closed = False

    @staticmethod
    def _listener(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(1)
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        return sock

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
    def hung(self) -> bool:
        """Bytes have waited for ``hung_after_s`` of wall time, offered to the client all along
        (a rig that stopped sending meanwhile does not count), and it took none of them."""
        waiting = self._waiting_since
        return waiting is not None and self._last_try - waiting > self.hung_after_s

    def _tried(self) -> None:
        now = self.clock()
        if self._waiting_since is not None and now - self._last_try > _UNWATCHED_S:
            self._waiting_since += now - self._last_try  # nobody offered the bytes meanwhile
        self._last_try = now

    @property
    def pending(self) -> int:
        return len(self._out)

    def fileno(self) -> int:
        """The listening socket's file descriptor, -1 while a client has the port."""
        return self.listen_fd

    def read_fds(self) -> list[socket.socket]:
        """Sockets to watch for reading (the listener or the client)."""
        return (
            [self._listen]
            if self._client is None and self._listen is not None
            else [self._client]
            if self._client is not None
            else []
        )

    def write_fds(self) -> list[socket.socket]:
        """The client, when bytes are waiting for it."""
        return [self._client] if self._client is not None and self._out else []

    def poll(self) -> bytes:
        """Accepts a waiting client, flushes what it can, returns what the client sent."""
        if self._client is None:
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
        if self._listen is None:
            self._relisten()
            return
        try:
            conn, addr = self._listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        # The port is this client's: stop listening, so another is refused at connect time.
        self._listen.close()
        self._listen = None
        self.listen_fd = -1
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        self._client = conn
        self.client_fd = conn.fileno()
        self._out.clear()
        self._waiting_since = None
        self._hung_logged = False
        self.connections += 1
        if self.log:
            self.log(f"serial: client {addr[0]}:{addr[1]} connected")
        if self.on_connect:
            self.on_connect()

    def _relisten(self) -> None:
        """Listens on the port again once its client has gone."""
        if self._closed or self._client is not None or self._listen is not None:
            return
        try:
            self._listen = self._listener(self.host, self.port)
        except OSError as e:
            if not self._relisten_failed and self.log:
                self.log(f"serial: cannot listen on {self.host}:{self.port} again ({e.strerror}); retrying")
            self._relisten_failed = True
            return
        self._relisten_failed = False
        self.listen_fd = self._listen.fileno()

    def send(self, data: bytes) -> None:
        """Queues device bytes for the client (dropped when no client is connected, like a UART
        with nothing listening, and beyond the buffer when the client is hung) and sends what
        the socket takes now."""
        if self._client is None or not data:
            return
        if self._out:
            self._tried()
            if self.hung:
                room = max(0, self.buffer_limit - len(self._out))
                self.unread_dropped += len(data) - min(room, len(data))
                data = data[:room]
                if not self._hung_logged and self.log:
                    self._hung_logged = True
                    self.log(
                        f"serial: the client has read nothing for {self.hung_after_s:g} s: running on at "
                        "real time, dropping what it does not read"
                    )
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
            self._waiting_since = self._last_try = self.clock()

    def flush(self) -> None:
        if self._client is None or not self._out:
            return
        self._tried()
        try:
            n = self._client.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop("connection reset")
            return
        del self._out[:n]
        self.bytes_sent += n
        if n:  # the client reads again
            self._waiting_since = self._last_try if self._out else None
            self._hung_logged = False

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
            self._waiting_since = None
        if self.log:
            self.log(f"serial: client gone ({why})")
        self._relisten()
        if self.on_disconnect:
            self.on_disconnect()

    def close(self) -> None:
        self._closed = True
        if self._client is not None:
            self._client.close()
            self._client = None
            self.client_fd = -1
        if self._listen is not None:
            self._listen.close()
            self._listen = None
            self.listen_fd = -1
