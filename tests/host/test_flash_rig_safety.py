"""``host flash`` into a virtual rig when something goes wrong, and builds that know their checkout.

- A hash check that fails puts the rig's previous image back and resets the board into it: the
  board answers with the previous weights hash, and the error says both.
- A build that did not compile the new header (its dependency files name another checkout's
  header, or the build left the image older than the header) is a build error, and the rig's
  image is not touched.
- ``make -C sim`` in a copy of a checkout (its build folder copied along) rebuilds against the
  copy's own sources: no dependency file under its build folder names the first checkout.

Expected hashes are the ones the headers state (read with a regex, flash_helpers).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from flash_helpers import HEADER, REPO, TEST_WEIGHTS, stated_hash
from pneumarc.device import connect
from pneumarc.errors import PneumaError
from pneumarc.flash import virtual_rig
from pneumarc.flash.header import read_header
from pneumarc.sim import rigs
from pneumarc.sim.board import ReflashableCommand
from pneumarc.sim.rig import VirtualRig

ALL5 = TEST_WEIGHTS / "all5" / "readout_weights.h"
P1P2P5 = TEST_WEIGHTS / "p1p2p5" / "readout_weights.h"


def make_native(sim_dir: Path, out: Path, include: Path | None = None) -> None:
    cxx = ["SIM_CXX=g++" + (f" -iquote {include}" if include else "")]
    done = subprocess.run(
        ["make", "-s", "-C", str(sim_dir), f"OUT={out}", *cxx, f"{out}/libboard_native.so"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.fixture
def rig(native, tmp_path: Path):
    """A native virtual rig running a copy of build/sim/libboard_native.so (the default header),
    registered in a rigs folder of its own as ``host sim`` registers itself."""
    source = Path(native[0]).with_name("libboard_native.so")
    image = tmp_path / "rig" / "libboard_native.so"
    image.parent.mkdir()
    shutil.copy2(source, image)
    command = ReflashableCommand([str(image)], [image])
    r = VirtualRig("native", "sealed", 2.0, seed=3, command=command, mocap=None, log=lambda _line: None)
    r.start()
    rigs_dir = tmp_path / "rigs"
    rigs.register(r.serial_url, "native", command, rigs_dir)
    try:
        yield r, image, rigs_dir
    finally:
        r.close()


def test_a_failed_hash_check_restores_the_previous_image_and_it_runs(rig, tmp_path: Path, monkeypatch) -> None:
    r, image, rigs_dir = rig
    before = image.read_bytes()
    other = tmp_path / "other"
    make_native(REPO / "sim", other, ALL5.parent)  # an image that runs other weights than the header's
    monkeypatch.setattr(virtual_rig, "build_sim_image", lambda *_a, **_k: other / "libboard_native.so")
    header = read_header(P1P2P5)
    with pytest.raises(PneumaError) as e:
        virtual_rig.flash_virtual_rig(
            header, r.serial_url, log=lambda _line: None, rigs_dir=rigs_dir, build_root=tmp_path / "flash"
        )
    default, wrong = stated_hash(HEADER.read_text()), stated_hash(ALL5.read_text())
    message = str(e.value)
    assert "\n" not in message
    assert (
        f"reports weights hash 0x{wrong:08X} after flashing, the header 0x{stated_hash(P1P2P5.read_text()):08X}"
        in message
    )
    assert f"the previous image is back and running (weights hash 0x{default:08X})" in message
    assert image.read_bytes() == before
    with connect(r.serial_url) as device:
        assert device.info.fields["weights_hash"] == default


@pytest.mark.parametrize("fault", ["deps name another checkout", "build did nothing"])
def test_a_build_that_did_not_compile_the_new_header_is_a_build_error(
    fault: str, rig, tmp_path: Path, monkeypatch
) -> None:
    r, image, rigs_dir = rig
    before = image.read_bytes()
    build_root = tmp_path / "flash"
    virtual_rig.build_sim_image(read_header(ALL5), "native", build_root)  # an earlier flash's build
    obj = build_root / "sim-native" / "obj"
    elsewhere = tmp_path / "elsewhere" / "build" / "flash" / "sim-native" / "include"
    if fault == "deps name another checkout":  # and that checkout's header is there, older than the objects
        elsewhere.mkdir(parents=True)
        shutil.copy(ALL5, elsewhere / "readout_weights.h")
        os.utime(elsewhere / "readout_weights.h", (1e9, 1e9))
        for dep in obj.rglob("*.d"):
            dep.write_text(dep.read_text().replace(str(build_root / "sim-native" / "include"), str(elsewhere)))
    else:
        monkeypatch.setattr(virtual_rig, "run_build", lambda *_a, **_k: None)  # "make" exits 0 having built nothing
    with pytest.raises(PneumaError) as e:
        virtual_rig.flash_virtual_rig(
            read_header(P1P2P5), r.serial_url, log=lambda _line: None, rigs_dir=rigs_dir, build_root=build_root
        )
    message = str(e.value)
    assert "did not compile the new header" in message and "hash" not in message, message
    if fault == "deps name another checkout":
        assert str(elsewhere / "readout_weights.h") in message
    assert image.read_bytes() == before, "nothing was installed"
    with connect(r.serial_url) as device:
        assert device.info.fields["weights_hash"] == stated_hash(HEADER.read_text())


def test_a_copied_checkout_rebuilds_against_its_own_sources(tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    for part in ("sim", "firmware"):
        shutil.copytree(REPO / part, first / part, ignore=shutil.ignore_patterns("*.pio*"))
    make_native(first / "sim", first / "build" / "sim")
    shutil.copytree(first, second, symlinks=True)  # the build folder comes along, timestamps kept
    header = second / "firmware" / "include" / "readout_weights.h"
    shutil.copy(ALL5, header)
    os.utime(header)
    make_native(second / "sim", second / "build" / "sim")
    deps = list((second / "build" / "sim").rglob("*.d"))
    assert deps and not [d for d in deps if str(first) in d.read_text()], "no dependency file names the first"
    readout_o = next((second / "build" / "sim").rglob("readout.o"))
    assert readout_o.stat().st_mtime_ns > header.stat().st_mtime_ns, "the copy's header was compiled"
