"""A NatNet client: rigid bodies from Motive or the virtual rig, as :class:`MocapFrame` objects.

>>> with NatNetClient("natnet://127.0.0.1:1511?command_port=1510", bodies=("RB 1", 3)) as mocap:  # doctest: +SKIP
...     frame = mocap.get(timeout=1.0)
...     frame.bodies[3].orientation
"""

from __future__ import annotations

import dataclasses
import errno
import math
import platform
import queue
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

from pneumarc.errors import PneumaError
from pneumarc.mocap import natnet_decode as nd
from pneumarc.mocap.frames import NAN3, NAN4, BodyKey, MocapFrame, RigidBody, select_bodies
from pneumarc.mocap.natnet_url import BITSTREAMS, NatNetURL, parse_natnet_url

_T = TypeVar("_T")
_RETRY_S = 0.25  # a request not answered by then is sent again (UDP)
_KEEPALIVE_S = 1.0
_POLL_S = 0.05  # the receiver thread's longest wait: how soon close() is noticed
_BATCH = 64  # datagrams read from one socket before the receiver looks at its stop flag again
_JOIN_S = 0.5  # how long close() waits for the receiver (an on_frame that blocks) before closing anyway
_FAILING_AFTER = 20  # consecutive undecodable frames that make the stream an error ...
_FAILING_S = 1.0  # ... when no frame has decoded for this long (garbage among good frames is only counted)
_LATE_WINDOW = 16  # frames: one this far behind the last delivered is late, further is a restart
_WAY_SILENT_S = 0.5  # frames come the other way: taken once the way followed is silent this long
_RECV_BYTES = 65536
# SO_TIMESTAMPNS, which Python does not name: 35 in Linux's asm-generic/socket.h, which these
# architectures use (others number it differently, and are stamped at the read).
_GENERIC_SOCKET_H = {"x86_64", "i686", "aarch64", "armv7l", "armv6l", "riscv64"}
_SO_TIMESTAMPNS = 35 if sys.platform == "linux" and platform.machine() in _GENERIC_SOCKET_H else None
_TIMESPEC = struct.Struct("@ll")  # struct timespec: tv_sec, tv_nsec


@dataclass
class NatNetStats:
    """Counters of one :class:`NatNetClient` since it opened."""

    frames: int = 0
    """Frames delivered (to the queue or to ``on_frame``)."""
    dropped: int = 0
    """Frames thrown away, oldest first, because the queue was full."""
    duplicates: int = 0
    """Frames that also came the other way (a server that sends to the data port and to the
    command socket, as the virtual rig in unicast mode): the client follows one way, the first
    to bring a frame, and takes the other only when the first has been silent for a while."""
    late: int = 0
    """Frames dropped because a later one had been delivered (UDP reordering), or that came
    again: frames are delivered in increasing frame number, each once."""
    decode_errors: int = 0
    """Frames that did not decode as the agreed bitstream (also counted in ``bad_datagrams``)."""
    early: int = 0
    """Frames that arrived while the client was still opening (not delivered)."""
    other_messages: int = 0


def _stamp_arrivals(s: socket.socket) -> None:
    """Asks the kernel to stamp each datagram's arrival.

    ``host_rx_s`` is on ``time.monotonic()``'s clock and is when the datagram arrived: on Linux
    the kernel stamps each datagram as it comes in (``SO_TIMESTAMPNS``, wall clock), and the time
    it then waited for the receiver thread is subtracted from ``time.monotonic()`` at the read, so
    a thread held up (by the GIL, by a slow ``on_frame``) does not shift the stamps. Elsewhere it
    is ``time.monotonic()`` when ``recvmsg`` returns. A stamp is never earlier than the one of the
    datagram before it on the same socket: the two clocks are read one after the other, and a
    thread preempted between the reads would otherwise put a datagram of a burst (the virtual
    rig's unpaced batches, a Wi-Fi link's bunching) a few tens of microseconds before the last."""
    if _SO_TIMESTAMPNS is not None:
        try:
            s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            pass


def _recv_stamped(s: socket.socket) -> tuple[bytes, float, object]:
    """One datagram, ``time.monotonic()`` of its arrival (at the read without a kernel stamp) and its sender."""
    packet, ancillary, _flags, addr = s.recvmsg(_RECV_BYTES, 64)
    now, wall = time.monotonic(), time.time()
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) == _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack(data)
            return packet, now - max(0.0, wall - (sec + nsec * 1e-9)), addr
    return packet, now, addr


def _sender(addr: object) -> str:
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else "an unknown sender"


def _resolve(host: str) -> str:
    try:
        return socket.gethostbyname(host)
    except OSError as e:
        raise PneumaError(f"cannot resolve the mocap host {host!r}: {e}") from e


class NatNetClient:
    """Receives a NatNet stream.

    Opening connects (server info), agrees the bitstream (asking the server to change it when the
    URL names another one), reads the model definitions, resolves ``bodies`` and starts a receiver
    thread; every step has a deadline (``timeout_s``), so a server that does not answer, or a
    stream without the selected bodies, is a one-line PneumaError, never a hang. Frames then go to
    ``on_frame`` (called on the receiver thread) or, without it, to a thread-safe queue read with
    :meth:`get`. Arrival times: see :func:`_stamp_arrivals`.

    A malformed datagram (too short for its header, an unknown message id, a frame or model
    definitions that do not decode; :mod:`pneumarc.mocap.natnet_bitstream` bounds the work on it
    by its length) is counted in :attr:`bad_datagrams`, its reason kept in
    :attr:`last_bad_datagram`, and skipped; both can be read from any thread. The receiver reads
    a bounded batch between looks at its stop flag, so a flood cannot hold it, and :meth:`close`
    returns within a second whatever ``on_frame`` does. In unicast the client sends a keep-alive
    every second, as the SDK's client does, and a disconnect when it closes.

    Args:
        url: ``natnet://...`` (:mod:`pneumarc.mocap.natnet_url`).
        bodies: the rigid bodies to deliver, by id or name; None for all the model definitions list.
        timeout_s: how long each opening step may wait for the server.
        on_frame: called with each frame on the receiver thread; without it frames are queued.
        queue_size: frames the queue holds before the oldest are dropped (counted).

    ``bad_datagrams`` and ``last_bad_datagram`` count and explain the malformed datagrams
    skipped so far; ``stats`` holds the other counters.
    """

    def __init__(
        self,
        url: str,
        bodies: Sequence[BodyKey] | None = None,
        *,
        timeout_s: float = 2.0,
        on_frame: Callable[[MocapFrame], None] | None = None,
        queue_size: int = 100_000,
    ) -> None:
        self.url: NatNetURL = parse_natnet_url(url)
        self.timeout_s = float(timeout_s)
        self.stats = NatNetStats()
        self.bad_datagrams: int = 0
        """Datagrams counted and skipped as malformed (see the class docstring)."""
        self.last_bad_datagram: str | None = None
        """The reason, one line, of the latest of them; None while there is none."""
        self.frames: queue.Queue[MocapFrame] = queue.Queue(maxsize=max(1, queue_size))
        self._on_frame = on_frame
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last: tuple[int, float] | None = None  # frame number and timestamp last delivered
        self._way: socket.socket | None = None  # the socket frames are taken from
        self._way_rx = -math.inf
        self._last_rx: dict[int, float] = {}  # socket's fd -> host_rx_s of its latest datagram
        self._failing = 0
        self._good_rx = -math.inf  # host_rx_s of the latest frame that decoded
        self._last_decode_error = ""
        self._models_asked_s = -math.inf
        self._closed = False
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._server_addr = (_resolve(self.url.server), self.url.command_port)
        try:
            self._open_sockets()
            self.server: nd.ServerInfo = self._connect()
            self.bitstream: tuple[int, int] = self._agree_bitstream()
            self.rigid_bodies: dict[int, str] = self._model_definitions()
            self.selected: tuple[int, ...] = select_bodies(self.rigid_bodies, bodies, "mocap stream")
        except BaseException:
            self._close_sockets()
            raise
        self._names = dict(self.rigid_bodies)
        self._last_keepalive = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()

    # ---- opening ---------------------------------------------------------------------------

    def _open_sockets(self) -> None:
        u = self.url
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd = cmd
        cmd.bind((u.interface if u.multicast and u.interface != "0.0.0.0" else "", 0))
        cmd.setblocking(False)
        _stamp_arrivals(cmd)
        if u.multicast:
            self._data = self._multicast_socket()
            return
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            data.bind((_resolve(u.host), u.data_port))
        except OSError as e:
            data.close()
            if e.errno == errno.EADDRINUSE:
                raise PneumaError(
                    f"mocap data port {u.host}:{u.data_port} is in use: is another mocap client listening there?"
                ) from e
            if e.errno != errno.EADDRNOTAVAIL:
                raise PneumaError(f"cannot listen on the mocap data port {u.host}:{u.data_port}: {e.strerror}") from e
            return  # a remote server: frames come to the command socket (Motive's unicast)
        data.setblocking(False)
        _stamp_arrivals(data)
        self._data = data

    def _multicast_socket(self) -> socket.socket:
        u = self.url
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other clients on this machine
            # Bound to the group, the socket gets that group's datagrams only (not on Windows).
            s.bind(("" if sys.platform == "win32" else u.host, u.data_port))
            mreq = socket.inet_aton(u.host) + socket.inet_aton(u.interface)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        except OSError as e:
            s.close()
            raise PneumaError(
                f"cannot join the mocap multicast group {u.host}:{u.data_port} on interface "
                f"{u.interface}: {e.strerror or e}"
            ) from e
        s.setblocking(False)
        _stamp_arrivals(s)
        return s

    def _send(self, packet: bytes) -> None:
        if self._cmd is None:
            raise PneumaError(
                f"cannot send to the NatNet server {self.url.server}:{self.url.command_port}: the "
                "client's sockets are not open"
            )
        try:
            self._cmd.sendto(packet, self._server_addr)
        except OSError as e:
            raise PneumaError(
                f"cannot send to the NatNet server {self.url.server}:{self.url.command_port}: {e.strerror or e}"
            ) from e

    def _bad(self, reason: str) -> None:
        """Counts a malformed datagram; the reason is set first, so a reader that sees the count sees it."""
        self.last_bad_datagram = reason
        self.bad_datagrams += 1

    def _request(self, packet: bytes, want: tuple[int, ...], what: str, decode: Callable[[int, bytes], _T]) -> _T:
        """Sends ``packet`` until a reply with an id in ``want`` comes to the command socket and
        ``decode(message_id, payload)`` takes it; a reply it refuses is a bad datagram."""
        deadline = time.monotonic() + self.timeout_s
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                bad = f"; the last bad datagram: {self.last_bad_datagram}" if self.last_bad_datagram else ""
                raise PneumaError(
                    f"no {what} from the NatNet server at {self.url.server}:{self.url.command_port} "
                    f"within {self.timeout_s:g} s (is Motive streaming, or `host sim` running?){bad}"
                )
            if now >= next_send:
                self._send(packet)
                next_send = now + _RETRY_S
            socks = [s for s in (self._cmd, self._data) if s is not None]
            ready, _, _ = select.select(socks, [], [], max(0.0, min(next_send, deadline) - now))
            for s in ready:
                for message_id, payload, sender in self._recv_batch(s):
                    if message_id == nd.NAT_FRAMEOFDATA:
                        self.stats.early += 1
                    elif s is self._cmd and message_id in want:
                        try:
                            return decode(message_id, payload)
                        except nd.NatNetDecodeError as e:
                            self._bad(f"{e} (message {message_id} from {sender})")
                    else:
                        self.stats.other_messages += 1

    def _recv_batch(self, s: socket.socket) -> list[tuple[int, bytes, str]]:
        """Up to ``_BATCH`` datagrams waiting on ``s``, split; malformed headers are counted here."""
        out = []
        for _ in range(_BATCH):
            try:
                packet, addr = s.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ECONNREFUSED after a request to a port nobody had yet: try again later
                break
            split = self._split(packet, _sender(addr))
            if split is not None:
                out.append((*split, _sender(addr)))
        return out

    def _split(self, packet: bytes, sender: str) -> tuple[int, bytes] | None:
        try:
            message_id, payload = nd.split_packet(packet)
        except nd.NatNetDecodeError as e:
            self._bad(f"{e} (from {sender})")
            return None
        if message_id not in nd.KNOWN_MESSAGES:
            self._bad(
                f"NatNet datagram of {len(packet)} bytes with message id {message_id}, "
                f"which NatNet does not define (from {sender})"
            )
            return None
        return message_id, payload

    def _connect(self) -> nd.ServerInfo:
        return self._request(
            nd.encode_connect(self.url.bitstream or (4, 1)),
            (nd.NAT_SERVERINFO,),
            "server info",
            lambda _m, payload: nd.decode_server_info(payload),
        )

    def _agree_bitstream(self) -> tuple[int, int]:
        have = self.server.bitstream
        want = self.url.bitstream
        if want is None or want == have:
            if have not in BITSTREAMS:
                valid = ", ".join(f"{a}.{b}" for a, b in BITSTREAMS)
                raise PneumaError(
                    f"the NatNet server {self.server.name!r} streams bitstream {have[0]}.{have[1]}; "
                    f"this client decodes {valid}"
                )
            return have
        command = f"Bitstream,{want[0]}.{want[1]}"
        message_id, payload = self._request(
            nd.encode_request(nd.NAT_REQUEST, command),
            (nd.NAT_RESPONSE, nd.NAT_UNRECOGNIZED_REQUEST),
            "answer to " + command,
            lambda m, payload: (m, payload),
        )
        ok = message_id == nd.NAT_RESPONSE and len(payload) >= 4 and int.from_bytes(payload[:4], "little") == 0
        if not ok:
            raise PneumaError(
                f"the NatNet server streams bitstream {have[0]}.{have[1]} and refused {command!r}; "
                f"set the bitstream in its streaming settings, or drop bitstream= from the URL"
            )
        return want

    def _model_definitions(self) -> dict[int, str]:
        return self._request(
            nd.encode_request(nd.NAT_REQUEST_MODELDEF),
            (nd.NAT_MODELDEF,),
            "model definitions",
            lambda _m, payload: nd.decode_model_definitions(payload, self.bitstream),
        )

    # ---- receiving -------------------------------------------------------------------------

    def _run(self) -> None:
        socks = [s for s in (self._cmd, self._data) if s is not None]
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select(socks, [], [], _POLL_S)
                for s in ready:
                    self._receive(s)
                if not self.url.multicast and time.monotonic() - self._last_keepalive >= _KEEPALIVE_S:
                    self._last_keepalive = time.monotonic()
                    self._send_quietly(nd.encode_request(nd.NAT_KEEPALIVE))
        except (OSError, ValueError) as e:
            if not self._stop.is_set():  # a socket failed under us (closing makes these too)
                self._error = PneumaError(f"the mocap receiver stopped: {e}")

    def _send_quietly(self, packet: bytes) -> None:
        if self._cmd is None:
            return
        try:
            self._cmd.sendto(packet, self._server_addr)
        except OSError:  # a lost keep-alive or request is sent again later, as UDP is
            pass

    def _receive(self, s: socket.socket) -> None:
        for _ in range(_BATCH):
            if self._stop.is_set():
                return
            try:
                packet, rx, addr = _recv_stamped(s)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            # A socket's datagrams are read in the order they arrived: so are their stamps, even
            # when the thread was held up between its two clock reads in _recv_stamped.
            rx = max(rx, self._last_rx.get(s.fileno(), -math.inf))
            self._last_rx[s.fileno()] = rx
            split = self._split(packet, _sender(addr))
            if split is None:
                continue
            message_id, payload = split
            if message_id == nd.NAT_FRAMEOFDATA:
                self._frame(s, payload, rx, addr)
            elif message_id == nd.NAT_MODELDEF and s is self._cmd:
                try:
                    self._names.update(nd.decode_model_definitions(payload, self.bitstream))
                except nd.NatNetDecodeError as e:
                    self._bad(f"{e} (from {_sender(addr)})")
            else:
                self.stats.other_messages += 1

    def _follow(self, s: socket.socket, rx: float) -> bool:
        """Whether a frame that came by ``s`` is from the way followed (see NatNetStats.duplicates)."""
        if self._way is not s:
            if self._way is not None and rx - self._way_rx < _WAY_SILENT_S:
                self.stats.duplicates += 1
                return False
            self._way = s
        self._way_rx = rx
        return True

    def _frame(self, s: socket.socket, payload: bytes, rx: float, addr: object) -> None:
        if self._stop.is_set():  # closing, or on_frame failed: deliver nothing more
            return
        try:
            frame = nd.decode_frame(payload, self.bitstream, self.server.clock_hz, self._names, host_rx_s=rx)
        except nd.NatNetDecodeError as e:
            self.stats.decode_errors += 1
            self._failing += 1
            self._last_decode_error = str(e)
            self._bad(f"{e} (from {_sender(addr)})")
            return
        self._failing = 0
        self._good_rx = rx
        if not self._follow(s, rx):  # only a frame that decodes can claim the way (a bad one may be anyone's)
            return
        if self._last is not None:
            behind = self._last[0] - frame.frame_number  # further back than the window: a restart
            again = behind == 0 and self._last[1] == frame.timestamp_s
            if again or 0 < behind <= _LATE_WINDOW:
                self.stats.late += 1
                return
        self._last = (frame.frame_number, frame.timestamp_s)
        if frame.models_changed and rx - self._models_asked_s > 1.0:
            self._models_asked_s = rx
            self._send_quietly(nd.encode_request(nd.NAT_REQUEST_MODELDEF))
        bodies = {}
        for rb_id in self.selected:
            body = frame.bodies.get(rb_id)
            bodies[rb_id] = (
                body if body is not None else RigidBody(rb_id, self._names.get(rb_id, f"RB {rb_id}"), NAN3, NAN4, False)
            )
        frame = dataclasses.replace(frame, bodies=bodies)
        self.stats.frames += 1
        if self._on_frame is not None:
            try:
                self._on_frame(frame)
            except BaseException as e:  # kept for check() and get(); nothing more is delivered
                self._error = e
                self._stop.set()
            return
        while True:
            try:
                self.frames.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self.frames.get_nowait()
                    self.stats.dropped += 1
                except queue.Empty:
                    pass

    # ---- the caller's side -----------------------------------------------------------------

    def check(self) -> None:
        """Raises what stopped the receiver (``on_frame`` raised, a socket failed), or a
        PneumaError when the last frames did not decode and none has for a second (a wrong
        bitstream); else nothing. Malformed datagrams among good frames are only counted."""
        if self._error is not None:
            raise self._error
        if self._failing >= _FAILING_AFTER and time.monotonic() - self._good_rx > _FAILING_S:
            b = self.bitstream
            raise PneumaError(
                f"the last {self._failing} NatNet frames did not decode as bitstream {b[0]}.{b[1]}: "
                f"{self._last_decode_error}"
            )

    def get(self, timeout: float | None = None) -> MocapFrame | None:
        """The next frame from the queue; None after ``timeout`` seconds (None: wait for one)."""
        self.check()
        try:
            return self.frames.get(timeout=timeout)
        except queue.Empty:
            self.check()
            return None

    def drain(self) -> list[MocapFrame]:
        """Every frame queued now, oldest first, without waiting."""
        self.check()
        out = []
        while True:
            try:
                out.append(self.frames.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Stops the receiver, tells a unicast server that this client is gone, closes the sockets."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:  # it looks at the flag every _POLL_S and every _BATCH datagrams
            self._thread.join(_JOIN_S)
        if self._cmd is not None and not self.url.multicast:
            self._send_quietly(nd.encode_request(nd.NAT_DISCONNECT))
        self._close_sockets()

    def _close_sockets(self) -> None:
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()

    def __enter__(self) -> NatNetClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
