"""Fuzz pneumarc's NatNet decoder with random and mutated real-format datagrams.

    python3 tools/fuzz_natnet.py [-n 1000000] [--seed 1]

Builds frames of data, model definitions and server infos of all four bitstreams (3.0, 3.1,
4.0, 4.1) with random content in every section, by the layout of the NatNet SDK's
``PacketClient.cpp``, and feeds them, unmutated or truncated, bit-flipped, with a count made
huge, spliced, or replaced by random bytes, to ``pneumarc.mocap.natnet_decode``. Each must
decode or raise PneumaError, in no more reader steps than it has bytes; an unmutated one must
decode to what was written; nothing may print. Prints the count, the worst time per datagram
and the throughput; exits 1 on any failure. ``tests/host/test_mocap_natnet_fuzz.py`` runs a
fixed slice.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import gc
import heapq
import io
import random
import socket
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

from pneumarc.errors import PneumaError
from pneumarc.mocap import natnet_bitstream as nb
from pneumarc.mocap import natnet_decode as nd

VERSIONS = nb.BITSTREAMS
MUTATIONS = ("none", "truncate", "bitflip", "huge_count", "splice", "random")
KINDS = {1: "server info", 5: "model definitions", 7: "frame of data"}
_POOL = 4000  # real-format datagrams built per run; each is then mutated many times
_SLOWEST = 100  # the slowest datagrams are decoded again at the end, to tell their cost from the machine's
_HUGE = (0x7FFFFFFF, 0x7FFFFFF0, 0x10000000, 0x00100000, -1, -0x80000000)


@dataclass
class Sample:
    """A datagram as built: the packet, its bitstream, where its counts are, what it must decode to."""

    packet: bytes
    message_id: int
    version: tuple[int, int]
    counts: list[int]
    expected: object


class _Out:
    """A payload under construction that remembers where its counts and byte counts are."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.counts: list[int] = []

    def pack(self, fmt: str, *values: object) -> None:
        self.buf += struct.pack(fmt, *values)

    def count(self, n: int) -> None:
        self.counts.append(len(self.buf))
        self.pack("<i", n)

    def cstr(self, text: bytes) -> None:
        self.buf += text + b"\0"

    def open(self, sized: bool) -> int:
        """A 4.1 byte count, patched by :meth:`close`; -1 before 4.1."""
        if not sized:
            return -1
        self.counts.append(len(self.buf))
        self.pack("<i", 0)
        return len(self.buf)

    def close(self, at: int) -> None:
        if at >= 0:
            struct.pack_into("<i", self.buf, at - 4, len(self.buf) - at)

    def message(self, message_id: int) -> tuple[bytes, list[int]]:
        return struct.pack("<HH", message_id, len(self.buf)) + bytes(self.buf), [4 + c for c in self.counts]


def _f32(rng: random.Random, n: int) -> tuple[float, ...]:
    return struct.unpack(f"<{n}f", struct.pack(f"<{n}f", *(rng.uniform(-2.0, 2.0) for _ in range(n))))


def _name(rng: random.Random) -> bytes:
    return bytes(rng.choice(b"abcdefghijklmnopqrstuvwxyz_0123456789 ") for _ in range(rng.randint(1, 12)))


def _n(rng: random.Random, most: int) -> int:
    """How many items a section has: none half the time, as in most real streams."""
    return 0 if rng.random() < 0.5 else rng.randint(1, most)


def build_frame(rng: random.Random, v: tuple[int, int], big: bool = False) -> Sample:
    """Message 7 with random items in every section (``big``: up to 100 rigid bodies and 2,250
    labeled markers, a datagram of up to 66 kB); expected: :class:`natnet_bitstream.FrameData` fields."""
    sized = v >= (4, 1)
    o = _Out()
    frame_number = rng.randint(0, 2**31 - 1)
    o.pack("<i", frame_number)
    sets = _n(rng, 3)
    o.count(sets)
    at = o.open(sized)
    for _ in range(sets):
        o.cstr(_name(rng))
        m = rng.randint(0, 5)
        o.count(m)
        o.pack(f"<{3 * m}f", *_f32(rng, 3 * m))
    o.close(at)
    legacy = _n(rng, 4)
    o.count(legacy)
    at = o.open(sized)
    o.pack(f"<{3 * legacy}f", *_f32(rng, 3 * legacy))
    o.close(at)
    bodies = []
    ids = rng.sample(range(1, 1000), rng.randint(50, 100) if big else _n(rng, 6))
    o.count(len(ids))
    at = o.open(sized)
    for rb_id in ids:
        pos, rot, params = _f32(rng, 3), _f32(rng, 4), rng.randint(0, 0x7FFF)
        o.pack("<i3f4ffh", rb_id, *pos, *rot, rng.random() * 1e-3, params)
        bodies.append((rb_id, pos, rot, bool(params & 1)))
    o.close(at)
    skeletons = _n(rng, 2)
    o.count(skeletons)
    at = o.open(sized)
    for _ in range(skeletons):
        k = rng.randint(0, 3)
        o.pack("<i", rng.randint(0, 100))
        o.count(k)
        for _ in range(k):
            o.pack("<i3f4ffh", rng.randint(0, 100), *_f32(rng, 7), 0.0, 1)
    o.close(at)
    if sized:
        assets = _n(rng, 2)
        o.count(assets)
        at = o.open(sized)
        for _ in range(assets):
            o.pack("<i", rng.randint(0, 100))
            k = rng.randint(0, 2)
            o.count(k)
            for _ in range(k):
                o.pack("<i3f4ffh", rng.randint(0, 100), *_f32(rng, 7), 0.0, 1)
            m = rng.randint(0, 3)
            o.count(m)
            for _ in range(m):
                o.pack("<i3ffhf", rng.randint(0, 100), *_f32(rng, 3), 0.01, 0, 0.0)
        o.close(at)
    labeled = rng.randint(1000, 2250) if big else _n(rng, 5)  # with the rest, under 65,507 bytes (UDP)
    o.count(labeled)
    at = o.open(sized)
    for _ in range(labeled):
        o.pack("<i3ffhf", rng.randint(0, 2**20), *_f32(rng, 3), 0.014, rng.randint(0, 63), 0.0002)
    o.close(at)
    for _what in ("force plate", "device"):
        n = _n(rng, 2)
        o.count(n)
        at = o.open(sized)
        for _ in range(n):
            o.pack("<i", rng.randint(0, 100))
            channels = rng.randint(0, 3)
            o.count(channels)
            for _ in range(channels):
                frames = rng.randint(0, 3)
                o.count(frames)
                o.pack(f"<{frames}f", *_f32(rng, frames))
        o.close(at)
    timestamp = rng.uniform(0, 1e5)
    stamps = tuple(rng.randint(0, 2**64 - 1) for _ in range(3))
    o.pack("<IId", rng.randint(0, 2**32 - 1), rng.randint(0, 2**32 - 1), timestamp)
    o.pack("<QQQ", *stamps)
    precision = None
    if sized:
        precision = (rng.randint(0, 2**32 - 1), rng.randint(0, 2**32 - 1))
        o.pack("<II", *precision)
    params = rng.randint(-0x8000, 0x7FFF)
    o.pack("<h", params)
    if rng.random() < 0.5:
        o.pack("<i", 0)  # Motive's end-of-data tag
    packet, counts = o.message(7)
    return Sample(packet, 7, v, counts, (frame_number, tuple(bodies), timestamp, stamps, precision, params))


def _rb_description(o: _Out, rng: random.Random, v: tuple[int, int], rb_id: int, name: bytes) -> None:
    o.cstr(name)
    o.pack("<ii3f", rb_id, -1, *_f32(rng, 3))
    m = rng.randint(0, 3)
    o.count(m)
    o.pack(f"<{3 * m}f", *_f32(rng, 3 * m))
    o.pack(f"<{m}i", *(rng.randint(0, 100) for _ in range(m)))
    if v[0] >= 4:
        for _ in range(m):
            o.cstr(_name(rng))


def build_model_definitions(
    rng: random.Random, v: tuple[int, int], unknown: bool = True, types: tuple[int, ...] = (0, 1, 1, 1, 2, 3, 4, 5, 6)
) -> Sample:
    """Message 5 with data sets drawn from ``types`` (and, in 4.1, with ``unknown``, one of a type
    NatNet does not define, which its byte count lets a reader skip); expected: the rigid bodies."""
    sized = v >= (4, 1)
    o = _Out()
    kinds = [rng.choice(types) for _ in range(rng.randint(0, 6))]
    if sized and unknown and rng.random() < 0.2:
        kinds.insert(rng.randint(0, len(kinds)), rng.randint(7, 40))
    o.count(len(kinds))
    bodies = []
    ids = iter(rng.sample(range(1, 10_000), len(kinds)))
    for kind in kinds:
        o.pack("<i", kind)
        at = o.open(sized)
        if kind == 0:
            o.cstr(_name(rng))
            m = rng.randint(0, 4)
            o.count(m)
            for _ in range(m):
                o.cstr(_name(rng))
        elif kind == 1:
            rb_id, name = next(ids), _name(rng)
            _rb_description(o, rng, v, rb_id, name)
            bodies.append((rb_id, name))
        elif kind in (2, 6):
            o.cstr(_name(rng))
            if kind == 6:
                o.pack("<i", rng.randint(0, 3))
            o.pack("<i", rng.randint(0, 100))
            k = rng.randint(0, 3)
            o.count(k)
            for _ in range(k):
                _rb_description(o, rng, v, rng.randint(0, 100), _name(rng))
            if kind == 6:
                m = rng.randint(0, 3)
                o.count(m)
                for _ in range(m):
                    o.cstr(_name(rng))
                    o.pack("<i3ffh", rng.randint(0, 100), *_f32(rng, 3), 0.01, 0)
        elif kind in (3, 4):
            o.pack("<i", rng.randint(0, 100))
            if kind == 4:
                o.cstr(_name(rng))
            o.cstr(_name(rng))  # serial number
            if kind == 3:
                o.pack("<2f3f", *_f32(rng, 5))
                o.pack("<144f", *_f32(rng, 144))  # calibration matrix 12 x 12
                o.pack("<12f", *_f32(rng, 12))  # corners 4 x 3
            o.pack("<ii", rng.randint(0, 3), rng.randint(0, 3))
            m = rng.randint(0, 6)
            o.count(m)
            for _ in range(m):
                o.cstr(_name(rng))
        elif kind == 5:
            o.cstr(_name(rng))
            o.pack("<7f", *_f32(rng, 7))
        else:
            o.buf += rng.randbytes(rng.randint(0, 40))
        o.close(at)
    packet, counts = o.message(5)
    return Sample(packet, 5, v, counts, tuple(bodies))


def build_server_info(rng: random.Random, v: tuple[int, int]) -> Sample:
    """Message 1 (``sSender_Server``); expected: name, versions, clock, data port, multicast group."""
    name = _name(rng)
    app = tuple(rng.randint(0, 9) for _ in range(4))
    natnet = (v[0], v[1], rng.randint(0, 9), 0)
    clock, port = rng.randint(1, 2**63), rng.randint(0, 65535)
    group = f"239.255.{rng.randint(0, 255)}.{rng.randint(1, 254)}" if rng.random() < 0.5 else None
    payload = name.ljust(256, b"\0") + bytes(app) + bytes(natnet)
    payload += struct.pack("<QHB", clock, port, group is not None) + (socket.inet_aton(group) if group else bytes(4))
    packet = struct.pack("<HH", 1, len(payload)) + payload
    return Sample(packet, 1, v, [], (name.decode(), app, natnet, clock, port, group))


def build(rng: random.Random) -> Sample:
    v = rng.choice(VERSIONS)
    roll = rng.random()
    if roll < 0.65:
        return build_frame(rng, v, big=rng.random() < 0.01)
    if roll < 0.95:
        return build_model_definitions(rng, v)
    return build_server_info(rng, v)


def _with_size(data: bytearray) -> bytes:
    """The datagram with its header's payload size made true (so the payload reaches the decoder)."""
    if len(data) >= 4:
        struct.pack_into("<H", data, 2, min(len(data) - 4, 0xFFFF))
    return bytes(data)


def mutate(rng: random.Random, s: Sample, how: str) -> bytes:
    data = bytearray(s.packet)
    if how == "none":
        return s.packet
    if how == "truncate":
        cut = bytes(data[: rng.randint(0, len(data) - 1)])
        return _with_size(bytearray(cut)) if rng.random() < 0.8 else cut
    if how == "bitflip":
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(data)) if rng.random() < 0.1 else rng.randrange(4, len(data))
            data[i] ^= 1 << rng.randrange(8)
        return bytes(data)
    if how == "huge_count":
        if not s.counts:
            return mutate(rng, s, "bitflip")
        at = rng.choice(s.counts)
        old = struct.unpack_from("<i", data, at)[0]
        new = rng.choice((*_HUGE, rng.randint(2**16, 2**31 - 1), old + 1, old - 1, len(data) + rng.randint(1, 8)))
        struct.pack_into("<i", data, at, max(-(2**31), min(2**31 - 1, new)))
        return bytes(data)
    if how == "splice":
        i = rng.randint(4, len(data))
        if rng.random() < 0.5:
            data[i:i] = rng.randbytes(rng.randint(1, 16))
        else:
            del data[i : i + rng.randint(1, 16)]
        return _with_size(data)
    # random bytes, under a real header half the time
    body = rng.randbytes(
        rng.choice((rng.randint(0, 16), rng.randint(0, 1500), rng.randint(0, 1500), rng.randint(0, 65531)))
    )
    if rng.random() < 0.5:
        return struct.pack("<HH", rng.choice((1, 5, 7)), len(body)) + body
    return body


def decode(packet: bytes, bitstream: tuple[int, int]) -> tuple[object, int, int]:
    """What pneumarc's client does with a datagram: (result, reader steps, bytes of payload)."""
    message_id, payload = nd.split_packet(packet)
    if message_id == 7:
        data = nb.read_frame(payload, bitstream)
        nd.frame_from_data(data, bitstream, 1_000_000, {})
        return data, data.steps, len(payload)
    if message_id == 5:
        defs = nb.read_model_definitions(payload, bitstream)
        _names = {rb_id: name.decode("utf-8", "replace") for rb_id, name in defs.rigid_bodies}  # as the client
        return defs, defs.steps, len(payload)
    if message_id == 1:
        return nd.decode_server_info(payload), 0, len(payload)
    return None, 0, len(payload)


def matches(s: Sample, result: object) -> bool:
    """Whether an unmutated sample decoded to what was written into it."""
    if s.message_id == 7:
        r: nb.FrameData = result
        return (r.frame_number, r.rigid_bodies, r.timestamp, r.stamps, r.precision, r.params) == s.expected
    if s.message_id == 5:
        return result.rigid_bodies == s.expected
    i: nd.ServerInfo = result
    name, app, natnet, clock, port, group = s.expected
    return (i.name, i.server_version, i.natnet_version, i.clock_hz, i.data_port, i.multicast_group) == (
        name,
        app,
        natnet,
        clock,
        port,
        group,
    )


@dataclass
class Result:
    count: int = 0
    decoded: int = 0
    refused: int = 0
    failures: list[str] = field(default_factory=list)
    worst_s: float = 0.0
    """The longest wall time of one decode (includes the machine's preemptions)."""
    worst: str = ""
    worst_cpu_s: float = 0.0
    """The longest CPU time of one decode (the thread's own clock: preemption does not count)."""
    worst_cpu: str = ""
    worst_cpu_again_s: float = 0.0
    """The datagram of ``worst_cpu_s`` decoded again (the least of 5): what it costs by itself."""
    slowest_again_s: float = 0.0
    """The most any of the ``_SLOWEST`` slowest datagrams (by CPU) costs when decoded again."""
    slowest_again: str = ""
    cpu_s: array.array = field(default_factory=lambda: array.array("d"))
    total_s: float = 0.0
    most_steps_per_byte: float = 0.0
    by: Counter = field(default_factory=Counter)  # (mutation, version, kind) -> datagrams
    printed: str = ""


def _cpu_time(packet: bytes, bitstream: tuple[int, int]) -> float:
    c0 = time.thread_time()
    with contextlib.suppress(PneumaError):
        decode(packet, bitstream)
    return time.thread_time() - c0


def run(n: int, seed: int = 1) -> Result:
    """``n`` datagrams from ``seed``; nothing the decoder prints escapes (it is kept in ``printed``)."""
    rng = random.Random(seed)
    pool = [build(rng) for _ in range(min(n, _POOL))]
    gc.collect()
    gc.freeze()  # the pool is long-lived: the collector's full passes over it would be timed as decoding
    out = Result()
    captured = io.StringIO()
    worst_packet: tuple[bytes, tuple[int, int]] = (b"", VERSIONS[0])
    slowest: list[tuple[float, int, bytes, tuple[int, int], str]] = []  # a min-heap of the slowest by CPU
    started = time.perf_counter()
    with contextlib.redirect_stdout(captured):
        for _ in range(n):
            s = rng.choice(pool)
            how = rng.choice(MUTATIONS)
            packet = mutate(rng, s, how)
            read_as = s.version if rng.random() < 0.9 else rng.choice(VERSIONS)
            out.count += 1
            out.by[(how, s.version, s.message_id)] += 1
            c0 = time.thread_time()
            t0 = time.perf_counter()
            try:
                result, steps, size = decode(packet, read_as)
            except PneumaError as e:
                dt, cpu = time.perf_counter() - t0, time.thread_time() - c0
                out.refused += 1
                steps, size = getattr(e, "steps", 0), max(0, len(packet) - 4)
                if how == "none" and read_as == s.version:
                    out.failures.append(f"an unmutated {KINDS[s.message_id]} ({s.version}) was refused: {e}")
                if "\n" in str(e):
                    out.failures.append(f"a multi-line error: {str(e)!r}")
            except Exception as e:  # noqa: BLE001 - anything but PneumaError is what the fuzz run looks for
                out.failures.append(
                    f"{type(e).__name__}: {e} on {how} {KINDS.get(s.message_id)} {s.version} "
                    f"read as {read_as}: {packet.hex()}"
                )
                continue
            else:
                dt, cpu = time.perf_counter() - t0, time.thread_time() - c0
                out.decoded += 1
                if how == "none" and read_as == s.version and not matches(s, result):
                    out.failures.append(f"an unmutated {KINDS[s.message_id]} ({s.version}) decoded to {result}")
            if steps > size:
                out.failures.append(f"{steps} reader steps on {size} bytes ({how} {KINDS.get(s.message_id)})")
            if size:
                out.most_steps_per_byte = max(out.most_steps_per_byte, steps / size)
            if dt > out.worst_s or cpu > out.worst_cpu_s:
                what = f"{KINDS.get(s.message_id)} {s.version[0]}.{s.version[1]}, {how}, {len(packet)} bytes"
                if dt > out.worst_s:
                    out.worst_s, out.worst = dt, what
                if cpu > out.worst_cpu_s:
                    out.worst_cpu_s, out.worst_cpu, worst_packet = cpu, what, (packet, read_as)
            out.cpu_s.append(cpu)
            if len(slowest) < _SLOWEST or cpu > slowest[0][0]:
                item = (
                    cpu,
                    out.count,
                    packet,
                    read_as,
                    f"{KINDS.get(s.message_id)} {s.version[0]}.{s.version[1]}, {how}, {len(packet)} bytes",
                )
                (heapq.heappush if len(slowest) < _SLOWEST else heapq.heapreplace)(slowest, item)
        out.total_s = time.perf_counter() - started
        if out.count:
            out.worst_cpu_again_s = min(_cpu_time(*worst_packet) for _ in range(5))
            for _cpu, _k, packet, read_as, what in slowest:
                again = min(_cpu_time(packet, read_as) for _ in range(5))
                if again > out.slowest_again_s:
                    out.slowest_again_s, out.slowest_again = again, what
    gc.unfreeze()
    out.printed = captured.getvalue()
    if out.printed:
        out.failures.append(f"the decoder printed {len(out.printed)} characters: {out.printed[:200]!r}")
    return out


def report(r: Result, seed: int) -> str:
    versions = " ".join(f"{a}.{b}" for a, b in VERSIONS)
    lines = [
        f"fuzz_natnet: {r.count:,} datagrams (seed {seed}; bitstreams {versions}): {r.decoded:,} decoded, "
        f"{r.refused:,} refused with a PneumaError, {len(r.failures)} failures"
    ]
    per = Counter()
    for (how, _v, _k), c in r.by.items():
        per[how] += c
    lines.append("  mutations: " + ", ".join(f"{how} {per[how]:,}" for how in MUTATIONS))
    mean_us = r.total_s / max(r.count, 1) * 1e6
    cpu = sorted(r.cpu_s)
    p9999 = cpu[min(len(cpu) - 1, int(len(cpu) * 0.9999))] if cpu else 0.0
    lines.append(
        f"  worst time per datagram: {r.worst_s * 1e3:.3f} ms wall ({r.worst}); "
        f"{r.worst_cpu_s * 1e3:.3f} ms CPU ({r.worst_cpu}), {r.worst_cpu_again_s * 1e3:.3f} ms when "
        f"decoded again"
    )
    lines.append(
        f"  the {_SLOWEST} slowest decoded again (least of 5 each): at most {r.slowest_again_s * 1e3:.3f} ms "
        f"({r.slowest_again})"
    )
    lines.append(
        f"  CPU time per decode: median {cpu[len(cpu) // 2] * 1e6 if cpu else 0:.1f} us, "
        f"99.99 % under {p9999 * 1e6:.1f} us"
    )
    lines.append(f"  mean {mean_us:.1f} us per datagram with its generation; {r.count / r.total_s:,.0f} datagrams/s")
    lines.append(f"  most reader steps per payload byte: {r.most_steps_per_byte:.3f} (bound 1)")
    lines += [f"  FAILURE: {f}" for f in r.failures[:10]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-n", type=int, default=1_000_000, help="datagrams (default 10^6)")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    r = run(a.n, a.seed)
    print(report(r, a.seed))
    return 1 if r.failures else 0


if __name__ == "__main__":
    sys.exit(main())
