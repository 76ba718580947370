"""The serial link, host side: a frame reader that never raises on bad bytes (:class:`FrameStream`),
and a command writer (:class:`CommandWriter`); the link itself: the README's "The link".
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import serial

from pneumarc import wire
from pneumarc.errors import PneumaError

try:
    import termios

    _HAVE_TERMIOS = True
except ImportError:  # Windows
    _HAVE_TERMIOS = False

_EVENT = wire.FRAME_TYPES["event"].id
_EVENT_BOOT = int(wire.EventCode.boot)


class ByteSource(Protocol):
    """What :class:`FrameStream` reads from: ``read(n)`` returns up to n bytes, b"" when idle.
    An ``in_waiting`` attribute (pyserial) is used when present, to read what has arrived."""

    def read(self, n: int, /) -> bytes | None: ...


class ByteSink(Protocol):
    """What :class:`CommandWriter` writes to."""

    def write(self, data: bytes, /) -> int | None: ...


def _zero_errors() -> dict[str, int]:
    return dict.fromkeys(wire.ERROR_KINDS, 0)


@dataclass
class LinkStats:
    """Counters of one :class:`FrameStream` since it was made."""

    frames: int = 0
    """Valid frames delivered."""
    errors: dict[str, int] = field(default_factory=_zero_errors)
    """Rejected frames per kind (framing, crc, length, type), as the firmware counts its rx errors."""
    dropped_bytes: int = 0
    """Bytes thrown away with rejected frames, delimiters not counted."""
    seq_gaps: int = 0
    """Frames missing by their seq: a jump from 7 to 10 counts 2. seq is u16 and wraps."""
    duplicates: int = 0
    """Frames whose seq repeats the previous one (delivered all the same)."""
    reboots: int = 0
    """Boot events after the first frame: the device restarted and its seq with it (no gap counted)."""

    @property
    def error_count(self) -> int:
        """All rejected frames."""
        return sum(self.errors.values())


class FrameStream:
    """Turns link bytes into :class:`wire.Frame` objects, resynchronising on every 0x00.

    ``source``: anything with ``read(n)`` (a pyserial port, a file); None to use :meth:`feed` only.
    ``accept``: "device" (the default: what the host reads), "host" (read as the firmware
    does), or None for both; a frame of the other side is an error of kind "type".

    Bad input never raises: a rejected frame is counted in :attr:`stats` and kept in
    :attr:`last_error`, and bytes are dropped up to the next delimiter. Errors of the source
    itself (a port that went away) do propagate.

    Both work on any byte source or sink: a pyserial port (:func:`open_port` takes
    ``/dev/ttyACM0``, ``socket://127.0.0.1:PORT`` and ``loop://`` alike), a socket wrapper, a
    file, or nothing at all (:meth:`FrameStream.feed`). Port discovery, reconnects and the wait
    after the DTR reset are not done here.

    >>> stream = FrameStream()
    >>> [f.type for f in stream.feed(b"\\x02\\x55\\x00" + wire.encode_frame("event", 0, 42, {"code": 1, "arg": 0}))]
    ['event']
    >>> stream.stats.errors["length"], stream.stats.dropped_bytes
    (1, 2)
    """

    def __init__(
        self, source: ByteSource | None = None, *, accept: wire.Direction | None = "device", read_size: int = 256
    ) -> None:
        self.source = source
        self.accept: wire.Direction | None = accept
        self.read_size = read_size
        self.stats = LinkStats()
        self.last_error: wire.FrameError | None = None
        self._buf = bytearray()  # bytes of the current frame, up to wire.MAX_ENCODED_BYTES
        self._pending = 0  # bytes since the last delimiter, including those not kept
        self._last_seq: int | None = None
        self._ready: deque[wire.Frame] = deque()

    def feed(self, data: bytes | bytearray | memoryview) -> list[wire.Frame]:
        """Takes any chunk of link bytes; returns the frames it completed, in order."""
        data = bytes(data)
        out: list[wire.Frame] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._take(data, start, len(data))
                return out
            self._take(data, start, end)
            self._end_of_frame(out)
            start = end + 1

    def _take(self, data: bytes, start: int, end: int) -> None:
        n = end - start
        if n <= 0:
            return
        if self._pending + n <= wire.MAX_ENCODED_BYTES:
            self._buf += data[start:end]
        self._pending += n

    def _end_of_frame(self, out: list[wire.Frame]) -> None:
        n, self._pending = self._pending, 0
        if n == 0:  # two delimiters in a row: line noise, as the firmware treats it
            return
        try:
            if n > wire.MAX_ENCODED_BYTES:
                raise wire.FramingError(
                    f"frame: expected at most {wire.MAX_ENCODED_BYTES} bytes between "
                    f"delimiters ({wire.MAX_FRAME_BYTES} before COBS), got {n}"
                )
            frame = wire.decode_frame(bytes(self._buf), self.accept)
        except wire.FrameError as e:
            self.stats.errors[e.kind] += 1
            self.stats.dropped_bytes += n
            self.last_error = e
            return
        finally:
            self._buf.clear()
        self._count_seq(frame)
        self.stats.frames += 1
        out.append(frame)

    def _count_seq(self, frame: wire.Frame) -> None:
        last, self._last_seq = self._last_seq, frame.seq
        if last is None:
            return
        if frame.type_id == _EVENT and frame.fields["code"] == _EVENT_BOOT:
            self.stats.reboots += 1
            return
        step = (frame.seq - last) % wire.SEQ_MODULUS
        if step == 0:
            self.stats.duplicates += 1
        else:
            self.stats.seq_gaps += step - 1

    def read_chunk(self) -> bytes:
        """One read from the source: for a pyserial port, the first byte within its timeout and
        then everything already waiting (up to ``read_size``) without waiting again; for a file
        or stream, up to ``read_size`` bytes. b"" when the source is idle or exhausted."""
        if self.source is None:
            raise PneumaError("FrameStream: no source to read from (made without one: use feed())")
        waiting = getattr(self.source, "in_waiting", None)
        if not isinstance(waiting, int):
            return self.source.read(self.read_size) or b""
        head = self.source.read(max(1, waiting)) or b""
        if not head or not hasattr(self.source, "timeout"):
            return head
        # pyserial's socket:// port reports in_waiting as 1 whenever anything is there, which
        # would make one read per byte: take the rest with a zero timeout (returns at once).
        timeout = self.source.timeout
        self.source.timeout = 0
        try:
            return head + (self.source.read(self.read_size) or b"")
        finally:
            self.source.timeout = timeout

    def read_frame(self) -> wire.Frame | None:
        """The next frame from the source, reading as needed; None once a read comes back empty
        (a port's timeout with nothing received, or the end of a file)."""
        while not self._ready:
            chunk = self.read_chunk()
            if not chunk:
                return None
            self._ready.extend(self.feed(chunk))
        return self._ready.popleft()

    def __iter__(self) -> Iterator[wire.Frame]:
        """Frames from the source until it goes idle (see :meth:`read_frame`)."""
        while (frame := self.read_frame()) is not None:
            yield frame


def monotonic_us() -> int:
    """The host's monotonic clock in microseconds, wrapped to u32 as the header carries it."""
    return (time.monotonic_ns() // 1000) % wire.TIME_MODULUS


class CommandWriter:
    """Encodes host commands with an incrementing seq (from ``first_seq``, wrapping at 65536)
    and the time of ``clock_us`` (the host's monotonic µs clock by default) and writes them."""

    def __init__(self, sink: ByteSink, *, first_seq: int = 0, clock_us: Callable[[], int] = monotonic_us) -> None:
        self.sink = sink
        self.next_seq = first_seq % wire.SEQ_MODULUS
        self.clock_us = clock_us

    def send(self, frame_type: str | int, fields: Mapping[str, Any] | None = None, **kwargs: Any) -> wire.Frame:
        """Sends one host frame; fields as a mapping or keywords (enum fields take names too:
        ``send("start_waveform", waveform="circular", pmax_mpsi=10000, duration_ms=0,
        period_ms=10000)``). Returns the frame as sent, whose seq and time_us the device's
        ack or error echoes. Raises :class:`wire.EncodeError` for a device frame type or bad
        values, :class:`PneumaError` when the sink takes fewer bytes than given."""
        spec = wire.frame_spec(frame_type)
        if spec.direction != "host":
            raise wire.EncodeError(f"{spec.name}: expected a host frame type to send, got a {spec.direction} frame")
        values = {**(fields or {}), **kwargs}
        seq, time_us = self.next_seq, self.clock_us() % wire.TIME_MODULUS
        data = wire.encode_frame(spec.id, seq, time_us, values)
        written = self.sink.write(data)
        if isinstance(written, int) and written != len(data):
            raise PneumaError(f"{spec.name}: expected to write {len(data)} bytes, wrote {written}")
        self.next_seq = (seq + 1) % wire.SEQ_MODULUS
        return wire.decode_frame(data[:-1], "host")


def open_port(
    url: str, *, timeout: float | None = 0.1, baudrate: int = wire.BAUD_RATE, no_reset: bool = False, **kwargs: Any
) -> serial.Serial:
    """Opens ``url``: a device (``/dev/ttyACM0``, ``COM3``) with ``serial.Serial``, or a URL
    (``socket://HOST:PORT``, the virtual rig's, or ``loop://``) with ``serial.serial_for_url``.
    ``timeout`` is the read timeout in seconds, after which :class:`FrameStream` reports the
    link idle. ``no_reset``: open a
    device without the DTR reset where the OS allows it (:data:`NO_RESET_LIMITS`); without it,
    a device is reset even when an earlier ``no_reset`` session left DTR up. Raises PneumaError."""
    try:
        if "://" not in url:
            return _open_device(url, baudrate, timeout, no_reset, kwargs)
        if no_reset:
            raise PneumaError(
                f"--no-reset: {url} has no DTR line to hold (a virtual rig resets its board at every "
                "connection, as an Arduino does when DTR is pulsed): drop --no-reset"
            )
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, **kwargs)
    except (serial.SerialException, ValueError, OSError) as e:
        raise PneumaError(f"cannot open {url}: {e}") from e


NO_RESET_LIMITS = """\
An Arduino resets when DTR rises, which the OS does when it opens the port and undoes, where
the port's HUPCL flag is set (the default), when it closes it. --no-reset turns pyserial's
handshakes (dsrdtr, rtscts) off and, on Linux and macOS, clears HUPCL, so DTR stays up after
this session: the board is not reset by the next open, but it was by this one if DTR was down
(the first open after plugging it in, or after a session without --no-reset; `stty -F PORT
-hupcl` once prepares a port). On Windows DTR and RTS are held low from the open on, which
most drivers honour and some do not (those reset the board). A virtual rig's socket:// port
has no DTR. An open without --no-reset pulses DTR itself when it finds it left up."""
"""What ``--no-reset`` can and cannot do (the ``--help`` of the commands that take it)."""

DTR_PULSE_S = 0.05  # DTR low this long: the auto-reset capacitor (100 nF into 10 kΩ) has long recovered


def _open_device(path: str, baudrate: int, timeout: float | None, no_reset: bool, kwargs: dict) -> serial.Serial:
    """A serial device, without the DTR reset (``no_reset``) or with it guaranteed."""
    port = serial.Serial(None, baudrate=baudrate, timeout=timeout, dsrdtr=False, rtscts=False, **kwargs)
    port.port = path
    if no_reset and os.name == "nt":
        port.dtr = False  # applied with the port's first configuration, before any byte moves
        port.rts = False
    port.open()
    try:
        was_hupcl = set_hupcl(port, not no_reset)
        if not no_reset and was_hupcl is False:  # DTR stayed up after a --no-reset session: reset
            pulse_dtr(port)
    except BaseException:
        port.close()
        raise
    return port


def set_hupcl(port: Any, on: bool) -> bool | None:
    """Sets the termios HUPCL flag (drop DTR on close) of an open POSIX port; returns whether it
    was set before, or None where there is no termios (Windows) or the port is no terminal."""
    if not _HAVE_TERMIOS or not hasattr(port, "fileno"):
        return None
    try:
        fd = port.fileno()
        attrs = termios.tcgetattr(fd)
    except (termios.error, OSError, ValueError, serial.SerialException):
        return None
    was = bool(attrs[2] & termios.HUPCL)
    if was != on:
        attrs[2] = attrs[2] | termios.HUPCL if on else attrs[2] & ~termios.HUPCL
        try:
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as e:
            raise OSError(f"cannot {'set' if on else 'clear'} HUPCL: {e}") from None
    return was


def pulse_dtr(port: Any, low_s: float = DTR_PULSE_S) -> None:
    """DTR low, then high again: the Arduino's auto-reset. Ports without modem lines (a pty) ignore it."""
    try:
        port.dtr = False
        time.sleep(low_s)
        port.dtr = True
    except (serial.SerialException, OSError):
        pass


class Link:
    """A port with its :class:`FrameStream` (``frames``) and :class:`CommandWriter` (``commands``)."""

    def __init__(
        self,
        port: Any,
        *,
        accept: wire.Direction | None = "device",
        first_seq: int = 0,
        clock_us: Callable[[], int] = monotonic_us,
    ) -> None:
        self.port = port
        self.frames = FrameStream(port, accept=accept)
        self.commands = CommandWriter(port, first_seq=first_seq, clock_us=clock_us)

    @classmethod
    def open(cls, url: str, *, timeout: float | None = 0.1, **kwargs: Any) -> Link:
        """Opens ``url`` (see :func:`open_port`); extra keywords go to :class:`Link`."""
        return cls(open_port(url, timeout=timeout), **kwargs)

    def close(self) -> None:
        """Closes the port."""
        self.port.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
