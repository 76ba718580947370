"""A fixed slice of the NatNet fuzz run (``tools/fuzz_natnet.py``, 10^6 datagrams by default):
10^4 seeded datagrams of the four bitstreams, each decoding or raising PneumaError within its
length in reader steps, unmutated ones decoding to what was written, nothing printed; and
checks that the run's own checks can fail."""

from __future__ import annotations

import importlib.util
import random
import struct
import sys
from pathlib import Path

import pytest

from pneumarc.mocap import natnet_bitstream as nb
from pneumarc.mocap import natnet_decode as nd

SCRIPT = Path(__file__).resolve().parents[2] / "tools" / "fuzz_natnet.py"


@pytest.fixture(scope="module")
def fuzz():
    spec = importlib.util.spec_from_file_location("fuzz_natnet", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_natnet"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    yield module
    del sys.modules["fuzz_natnet"]


def test_ten_thousand_fuzzed_datagrams_decode_or_raise_the_projects_error(fuzz, capfd) -> None:
    r = fuzz.run(10_000, seed=20261221)
    assert r.failures == []
    assert r.count == 10_000 and r.decoded + r.refused == 10_000
    assert {v for _h, v, _k in r.by} == set(nb.BITSTREAMS)
    assert {h for h, _v, _k in r.by} == set(fuzz.MUTATIONS)
    assert {k for _h, _v, k in r.by} == {1, 5, 7}
    assert r.decoded > 1000 and r.refused > 1000, "both outcomes are exercised"
    assert 0 < r.most_steps_per_byte <= 1
    assert r.printed == "" and capfd.readouterr().out == ""


@pytest.mark.parametrize("v", nb.BITSTREAMS, ids=[f"{a}.{b}" for a, b in nb.BITSTREAMS])
def test_the_generators_packets_are_the_published_layout(fuzz, v) -> None:
    """A generated frame read with the bare layout (no pneumarc code): frame number first, the
    parameters last, but for an optional 4-byte end tag."""
    rng = random.Random(3)
    for _ in range(50):
        s = fuzz.build_frame(rng, v)
        message_id, size = struct.unpack_from("<HH", s.packet)
        assert (message_id, size) == (7, len(s.packet) - 4)
        assert struct.unpack_from("<i", s.packet, 4)[0] == s.expected[0]
        params = struct.pack("<h", s.expected[5])
        assert s.packet.endswith(params) or s.packet.endswith(params + bytes(4))
        assert all(struct.unpack_from("<i", s.packet, at)[0] >= 0 for at in s.counts)


def test_a_decoder_that_raises_anything_else_fails_the_run(fuzz, monkeypatch) -> None:
    def naive_split(packet: bytes) -> tuple[int, bytes]:
        message_id, _size = struct.unpack_from("<HH", packet)  # struct.error on a short datagram
        return message_id, packet[4:]

    monkeypatch.setattr(nd, "split_packet", naive_split)
    r = fuzz.run(2000, seed=5)
    assert any(f.startswith("error: ") for f in r.failures), r.failures[:3]  # struct.error


def test_a_decoder_that_prints_fails_the_run(fuzz, monkeypatch) -> None:
    real = nb.read_frame

    def chatty(payload: bytes, bitstream: tuple[int, int]) -> nb.FrameData:
        print("WARNING: Early return")
        return real(payload, bitstream)

    monkeypatch.setattr(nb, "read_frame", chatty)
    r = fuzz.run(200, seed=5)
    assert any("the decoder printed" in f for f in r.failures)


def test_a_decoder_that_works_beyond_its_bytes_fails_the_run(fuzz, monkeypatch) -> None:
    real = nb.read_model_definitions

    def busy(payload: bytes, bitstream: tuple[int, int]) -> nb.ModelDefinitions:
        got = real(payload, bitstream)
        return nb.ModelDefinitions(got.rigid_bodies, len(payload) + 1)  # one step more than it has bytes

    monkeypatch.setattr(nb, "read_model_definitions", busy)
    r = fuzz.run(300, seed=5)
    assert any("reader steps on" in f for f in r.failures)
