"""pneumarc's NatNet decoder beside two independent ones on the same real-format packets:
``natnetsdk`` (OptiTrack's Python client, Apache-2.0) and PyPI ``natnet`` (MIT).

The packets are the spec-built ones of ``natnet_helpers.py`` and random well-formed
ones of ``tools/fuzz_natnet.py`` (every section and data set type filled). Where a reference is
known to depart from ``PacketClient.cpp`` it is read the way that matches the C++: a 4.0 frame
through natnetsdk's 3.1 path (it reads a precision timestamp from 4.0 on), and PyPI natnet's
frame suffix not at 4.1 (it does not read the precision timestamp), nor its force plate
descriptions (it reads 3 corners where NatNetTypes.h has ``fCorners[4][3]``). Malformed packets are never
given to the references: they loop on the counts (see ``test_mocap_natnet_hostile.py``).
"""

from __future__ import annotations

import importlib.util
import random
import sys
from pathlib import Path

import natnet  # PyPI natnet (MIT), requirements-dev.txt
import natnetsdk.NatNetClient as natnetsdk_client  # natnetsdk, requirements-dev.txt
import pytest
from natnet.packet_buffer import PacketBuffer

from natnet_helpers import BODIES, VERSIONS, frame_packet, model_definitions_packet
from pneumarc.mocap import natnet_bitstream as nb
from pneumarc.mocap import natnet_decode as nd

IDS = [f"{a}.{b}" for a, b in VERSIONS]
U64 = 2**64 - 1
SCRIPT = Path(__file__).resolve().parents[2] / "tools" / "fuzz_natnet.py"
_sdk = natnetsdk_client.NatNetClient()
sdk_frame = _sdk._NatNetClient__unpack_mocap_data
sdk_models = _sdk._NatNetClient__unpack_data_descriptions


def load_fuzz():
    spec = importlib.util.spec_from_file_location("fuzz_natnet_refs", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_natnet_refs"] = module
    spec.loader.exec_module(module)
    return module


FUZZ = load_fuzz()


def frames(v: tuple[int, int]) -> list[bytes]:
    rng = random.Random(hash(v) & 0xFFFF)
    spec = [
        frame_packet(
            v, 4242, BODIES, 1234.5625, stamps=(1, 2**63 + 5, U64), precision=(1234, 1 << 31), params=0x02, end_tag=tag
        )
        for tag in (False, True)
    ]
    return [nd.split_packet(p)[1] for p in spec + [FUZZ.build_frame(rng, v).packet for _ in range(60)]]


def model_definitions(v: tuple[int, int], force_plates: bool = True) -> list[bytes]:
    rng = random.Random(hash(v) & 0xFFFF)
    types = (0, 1, 1, 1, 2, 3, 4, 5, 6) if force_plates else (0, 1, 1, 1, 2, 4, 5, 6)
    spec = [model_definitions_packet(v, [(1, "top"), (3, "tip"), (12, "wand")])]
    generated = [FUZZ.build_model_definitions(rng, v, unknown=False, types=types).packet for _ in range(60)]
    return [nd.split_packet(p)[1] for p in spec + generated]


def ours(payload: bytes, v: tuple[int, int]) -> tuple:
    d = nb.read_frame(payload, v)
    return d.frame_number, list(d.rigid_bodies), d.timestamp, d.stamps, d.precision, d.params


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_frames_decode_as_natnetsdk_decodes_them(v: tuple[int, int], capsys: pytest.CaptureFixture[str]) -> None:
    for payload in frames(v):
        offset, data = sdk_frame(payload, len(payload), *((3, 1) if v == (4, 0) else v))
        assert len(payload) - offset in (0, 4), "natnetsdk read the frame whole (but for an end tag)"
        s = data.suffix_data
        theirs = (
            data.prefix_data.frame_number,
            [(b.id_num, tuple(b.pos), tuple(b.rot), b.tracking_valid) for b in data.rigid_body_data.rigid_body_list],
            s.timestamp,
            (s.stamp_camera_mid_exposure & U64, s.stamp_data_received & U64, s.stamp_transmit & U64),
            (s.prec_timestamp_secs & 0xFFFFFFFF, s.prec_timestamp_frac_secs & 0xFFFFFFFF) if v >= (4, 1) else None,
            s.param,
        )
        assert ours(payload, v) == theirs
    capsys.readouterr()  # natnetsdk's own chatter, if any, is not ours


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_frames_decode_as_pypi_natnet_decodes_them(v: tuple[int, int]) -> None:
    for payload in frames(v):
        buf = PacketBuffer(payload)
        f = natnet.DataFrame.read_from_buffer(buf, natnet.Version(*v))
        mine = ours(payload, v)
        bodies = [(rb.id_num, tuple(rb.pos), tuple(rb.rot), rb.tracking_valid) for rb in f.rigid_bodies]
        assert (f.prefix.frame_number, bodies) == mine[:2]
        if v < (4, 1):  # natnet 0.3.0 does not read 4.1's precision timestamp, so not its suffix
            x = f.suffix
            assert (x.timestamp, (x.stamp_camera_mid_exposure, x.stamp_data_received, x.stamp_transmit), x.param) == (
                mine[2],
                mine[3],
                mine[5] & 0xFFFF,
            )
            assert len(payload) - buf.pointer in (0, 4)


def names(payload: bytes, v: tuple[int, int]) -> list[tuple[int, str]]:
    return [(rb_id, name.decode()) for rb_id, name in nb.read_model_definitions(payload, v).rigid_bodies]


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_model_definitions_decode_as_natnetsdk_decodes_them(v: tuple[int, int]) -> None:
    for payload in model_definitions(v):
        offset, descs = sdk_models(payload, len(payload), *v)
        assert offset == len(payload)
        assert [(d.id_num, bytes(d.sz_name).decode()) for d in descs.rigid_body_list] == names(payload, v)


@pytest.mark.parametrize("v", VERSIONS, ids=IDS)
def test_model_definitions_decode_as_pypi_natnet_decodes_them(v: tuple[int, int]) -> None:
    for payload in model_definitions(v, force_plates=False):
        mine = names(payload, v)
        buf = PacketBuffer(payload)
        theirs = natnet.DataDescriptions.read_from_buffer(buf, natnet.Version(*v))
        assert [(d.id_num, d.name) for d in theirs.rigid_bodies] == mine
        assert buf.pointer == len(payload)
