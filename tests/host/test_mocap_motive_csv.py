"""pneumarc.mocap.motive_csv on Motive CSV exports written here by hand, and on the virtual
rig's own export.

The hand-written files follow the published format (OptiTrack, "Data Export: CSV", and
shared/TOOLCHAIN.md's reference values): the metadata row, a blank row, the Type, Name and ID
rows, the component row and the header row ``Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,...`` with
each rigid body's quaternion (x, y, z, w) before its position and a mean marker error after
it; occluded frames are empty cells. ``REAL_LAYOUT`` copies the layout, not the data, of a
real Motive 2.x export published with the rOpenSci package pathviewr
(``inst/extdata/pathviewr_motive_example_data.csv``, format 1.23, 100 Hz): quoted hexadecimal
asset ids in the ID row, an empty header cell over each mean marker error, a frame with one
body occluded, and frame numbers and times that do not start at zero.
"""

from __future__ import annotations

import io
import random
from pathlib import Path

import numpy as np
import pytest

from pneumarc.errors import PneumaError
from pneumarc.mocap.motive_csv import MotiveCsvWriter, read_motive_csv
from pneumarc.sim.plant import RIGID_BODY_NAMES, RigidBodyPose

RB8 = ["Rigid Body"] * 8
COMPONENTS = "Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error"

PUBLISHED = f"""\
Format Version,1.23,Take Name,arm_take,Take Notes,,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,\
Capture Start Time,2024-03-01 10.00.00.000 AM,Capture Start Frame,0,Total Frames in Take,4,Total Exported Frames,4,\
Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global

,Type,{",".join(RB8)},Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,{",".join(RB8)},\
Marker,Marker,Marker
,Name,{",".join(["RB 1"] * 8)},RB 1:Marker1,RB 1:Marker1,RB 1:Marker1,RB 1:Marker1,{",".join(["RB 3"] * 8)},\
Unlabeled 1000,Unlabeled 1000,Unlabeled 1000
,ID,{",".join(["1"] * 8)},1:1,1:1,1:1,1:1,{",".join(["3"] * 8)},1000,1000,1000
,,{COMPONENTS},Position,Position,Position,Marker Quality,{COMPONENTS},Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,,X,Y,Z,W,X,Y,Z,,X,Y,Z
0,0.000000,0.000000,0.000000,0.000000,1.000000,0.100000,1.200000,0.300000,0.000120,0.11,1.21,0.31,1.0,\
0.130526,0.000000,0.000000,0.991445,0.100000,0.700000,0.300000,0.000200,0.5,0.5,0.5
1,0.008333,0.000000,0.000000,0.000000,1.000000,0.100000,1.200000,0.300000,0.000120,0.11,1.21,0.31,1.0,\
,,,,,,,,0.5,0.5,0.5
2,0.016667,0.000000,0.000000,0.000000,1.000000,0.100000,1.200000,0.300000,0.000120,,,,,\
0.258819,0.000000,0.000000,0.965926,0.100000,0.690000,0.310000,0.000210,,,
3,0.025000,0.000000,0.000000,0.000000,1.000000,0.100000,1.200000,0.300000,0.000120,0.11,1.21,0.31,1.0,\
0.382683,0.000000,0.000000,0.923880,0.100000,0.680000,0.320000,0.000220,0.5,0.5,0.5
"""


def text(csv_text: str, name: str = "take.csv") -> io.StringIO:
    f = io.StringIO(csv_text)
    f.name = name
    return f


def test_the_published_layout_reads_back_as_written() -> None:
    take = read_motive_csv(text(PUBLISHED))
    s = take.series
    assert take.info["Format Version"] == "1.23" and take.info["Capture Frame Rate"] == "120.000000"
    assert s.ids == (1, 3) and s.names == ("RB 1", "RB 3")
    assert s.frame_number.tolist() == [0, 1, 2, 3]
    assert s.time_s.tolist() == [0.0, 0.008333, 0.016667, 0.025]
    assert s.tracked.tolist() == [[True, True], [True, False], [True, True], [True, True]]
    assert s.orientation_xyzw[2, 1].tolist() == [0.258819, 0.0, 0.0, 0.965926], "X, Y, Z, W: scalar last"
    assert s.position_m[2, 1].tolist() == [0.1, 0.69, 0.31], "position after the quaternion"
    assert s.position_m[0, 0].tolist() == [0.1, 1.2, 0.3], "not the rigid-body marker columns"
    assert np.all(np.isnan(s.position_m[1, 1])) and np.all(np.isnan(s.orientation_xyzw[1, 1]))


def test_select_by_name_or_id_in_the_order_asked() -> None:
    s = read_motive_csv(text(PUBLISHED), bodies=("RB 3", 1)).series
    assert s.ids == (3, 1) and s.position_m[0, 0].tolist() == [0.1, 0.7, 0.3]


def test_frames_carry_the_time_column_and_no_receive_time() -> None:
    frames = read_motive_csv(text(PUBLISHED), bodies=(3,)).frames()
    assert [f.frame_number for f in frames] == [0, 1, 2, 3]
    assert [f.exposure_s for f in frames] == [0.0, 0.008333, 0.016667, 0.025]
    assert all(f.host_rx_s is None and f.timestamp_s == f.exposure_s for f in frames)
    assert frames[1].bodies[3].tracked is False and frames[3].bodies[3].orientation == (0.382683, 0.0, 0.0, 0.92388)


@pytest.mark.parametrize(("units", "scale"), [("Millimeters", 0.001), ("Centimeters", 0.01), ("Meters", 1.0)])
def test_length_units_become_metres(units: str, scale: float) -> None:
    csv_text = PUBLISHED.replace("Length Units,Meters", f"Length Units,{units}")
    s = read_motive_csv(text(csv_text)).series
    np.testing.assert_allclose(s.position_m[0, 0], np.array([0.1, 1.2, 0.3]) * scale)
    assert s.orientation_xyzw[0, 1].tolist() == [0.130526, 0.0, 0.0, 0.991445], "quaternions have no unit"


def test_a_millimetre_export_of_the_same_take_matches_the_metre_one() -> None:
    rows = PUBLISHED.splitlines()
    mm = [rows[0].replace("Length Units,Meters", "Length Units,Millimeters"), *rows[1:7]]
    mm.append(
        "0,0.000000,0,0,0,1,100.0,1200.0,300.0,0.12,110,1210,310,1.0,0.130526,0,0,0.991445,100.0,700.0,300.0,0.2,"
        "500,500,500"
    )
    s = read_motive_csv(text("\n".join(mm) + "\n")).series
    np.testing.assert_allclose(s.position_m[0], [[0.1, 1.2, 0.3], [0.1, 0.7, 0.3]], rtol=1e-12)


REAL_LAYOUT = (
    "Format Version,1.23,Take Name,sept-18_group_16-30,Take Notes,,Capture Frame Rate,100.000000,"
    "Export Frame Rate,100.000000,Capture Start Time,2019-09-18 04.30.02.695 PM,Total Frames in Take,190951,"
    "Total Exported Frames,190951,Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global\n"
    "\n"
    ",Type," + ",".join(["Rigid Body"] * 16) + "\n"
    ",Name," + ",".join(["device02"] * 8 + ["device05"] * 8) + "\n"
    ",ID," + ",".join(['"9E207518D8A311E969D7AB6B1FACE49B"'] * 8 + ['"CDF1C735D8A411E969D7AB6B1FACE49B"'] * 8) + "\n"
    ",," + ",".join([COMPONENTS] * 2) + "\n"
    "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,W,X,Y,Z,\n"
    "50100,501,0.1,-0.9,-0.1,0.412311,0.14,0.16,2.0,0.0001,0.0,0.9,-0.1,0.424264,0.17,0.24,2.66,0.0002\n"
    "50101,501.01,0.1,-0.9,-0.1,0.412311,0.13,0.16,1.97,0.0001,,,,,,,,\n"
    "50102,501.02,0.2,-0.9,-0.1,0.374166,0.12,0.17,1.95,0.0001,0.1,0.9,0.0,0.424264,0.18,0.23,2.66,0.0002\n"
)


def test_a_real_export_with_hexadecimal_asset_ids() -> None:
    take = read_motive_csv(text(REAL_LAYOUT, "pathviewr_layout.csv"), bodies=("device05", "device02"))
    s = take.series
    assert s.ids == (0xCDF1C735D8A411E969D7AB6B1FACE49B, 0x9E207518D8A311E969D7AB6B1FACE49B)
    assert s.frame_number.tolist() == [50100, 50101, 50102] and s.time_s.tolist() == [501.0, 501.01, 501.02]
    assert s.tracked[:, 0].tolist() == [True, False, True] and s.tracked[:, 1].all()
    assert s.orientation_xyzw[2, 0].tolist() == [0.1, 0.9, 0.0, 0.424264]
    assert s.position_m[2, 1].tolist() == [0.12, 0.17, 1.95]


def test_a_body_that_is_not_there_is_one_line_naming_what_is() -> None:
    with pytest.raises(PneumaError) as e:
        read_motive_csv(text(PUBLISHED, "lab/take.csv"), bodies=("RB 1", "tip"))
    assert str(e.value) == "lab/take.csv has rigid bodies 1 (RB 1), 3 (RB 3); no rigid body named 'tip'"
    with pytest.raises(
        PneumaError,
        match=r"^lab/take.csv has rigid bodies 1 \(RB 1\), 3 \(RB 3\); no rigid body "
        r"with id 2$",
    ):
        read_motive_csv(text(PUBLISHED, "lab/take.csv"), bodies=(2,))


def test_a_cell_that_is_not_a_number_names_its_row_and_column() -> None:
    bad = PUBLISHED.replace("2,0.016667,0.000000,0.000000,0.000000,", "2,0.016667,0.000000,0.000000,zero,")
    with pytest.raises(PneumaError) as e:
        read_motive_csv(text(bad))
    assert str(e.value) == "take.csv: row 10, column E (RB 1 Rotation Z): 'zero' is not a number"


def test_a_bad_cell_in_a_body_not_selected_is_not_read() -> None:
    bad = PUBLISHED.replace("2,0.016667,0.000000,0.000000,0.000000,", "2,0.016667,0.000000,0.000000,zero,")
    assert read_motive_csv(text(bad), bodies=(3,)).series.tracked[:, 0].tolist() == [True, False, True, True]


def test_a_bad_cell_beside_empty_ones_is_still_an_error() -> None:
    bad = PUBLISHED.replace(",,,,,,,,0.5,0.5,0.5", ",,nan?,,,,,,0.5,0.5,0.5")
    with pytest.raises(PneumaError, match=r"row 9, column Q \(RB 3 Rotation Z\): 'nan\?' is not a number"):
        read_motive_csv(text(bad))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("Rotation Type,Quaternion", "Rotation Type,XYZ"),
            "Rotation Type is XYZ; export with Rotation Type Quaternion",
        ),
        (
            ("Length Units,Meters", "Length Units,Inches"),
            "Length Units Inches: expected Meters, Centimeters or Millimeters",
        ),
        (("Format Version", "Version"), "row 1: expected Motive's CSV header starting 'Format Version'"),
        (("Frame,Time (Seconds)", "Frame,Seconds"), "row 7: expected the header row 'Frame,Time (Seconds),...'"),
        ((",Name,", ",Label,"), "expected the Type, Name and ID rows"),
    ],
)
def test_a_file_that_is_not_the_format_says_what_is_wrong(edit: tuple[str, str], message: str) -> None:
    with pytest.raises(
        PneumaError,
        match="^take.csv: .*" + message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.").replace("*", r"\*"),
    ):
        read_motive_csv(text(PUBLISHED.replace(*edit, 1)))


def test_a_rigid_body_without_its_w_column_is_an_error() -> None:
    lines = PUBLISHED.splitlines()
    lines[6] = lines[6].replace("X,Y,Z,W,X,Y,Z,,X,Y,Z,,X,Y,Z,W", "X,Y,Z,W,X,Y,Z,,X,Y,Z,,X,Y,Z,Q")
    with pytest.raises(PneumaError, match=r"rigid body 3 \(RB 3\) has no Rotation W column"):
        read_motive_csv(text("\n".join(lines)))


def test_a_missing_file_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(PneumaError, match="cannot read the Motive CSV .*nothing.csv"):
        read_motive_csv(tmp_path / "nothing.csv")


LATIN1_NAME = PUBLISHED.replace("arm_take", "Überarm", 1).encode("latin-1")  # Ü = 0xdc in Latin-1
LATIN1_ROW = PUBLISHED.replace("0.000120,0.11", "0.000120,0.11°", 1).encode("latin-1")  # ° = 0xb0, row 8
NOT_UTF8 = ": it is not UTF-8 text"
TAIL = "; export the take from Motive as CSV"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (LATIN1_NAME, f"{NOT_UTF8}: byte 0xdc at offset {PUBLISHED.index('arm_take')} (line 1) is not UTF-8{TAIL}"),
        (
            LATIN1_ROW,
            f"{NOT_UTF8}: byte 0xb0 at offset {PUBLISHED.index('0.000120,0.11') + 13} (line 8) is not UTF-8{TAIL}",
        ),
        (PUBLISHED.encode("utf-16"), f'{NOT_UTF8} but UTF-16 (a spreadsheet\'s "Unicode text"){TAIL}'),
        (b"\x89PNG\r\n\x1a\n" + bytes(64), f"{NOT_UTF8}: byte 0x89 at offset 0 (line 1) is not UTF-8{TAIL}"),
        (random.Random(11).randbytes(4096), NOT_UTF8),
        (b"Format Version,1.23\x00\x00\n" * 10, "take.csv: Rotation Type is not given"),  # NUL is text to csv
        (b"x" * 200_000, "take.csv: line 1: not a CSV file (field larger than field limit (131072))" + TAIL),
    ],
    ids=["latin-1 take name", "latin-1 cell", "utf-16", "png", "random bytes", "nul bytes", "one huge field"],
)
def test_a_file_that_is_not_utf8_text_is_one_line_naming_it(tmp_path: Path, data: bytes, message: str) -> None:
    path = tmp_path / "take.csv"
    path.write_bytes(data)
    with pytest.raises(PneumaError) as e:
        read_motive_csv(path)
    text_ = str(e.value)
    assert "\n" not in text_ and str(path) in text_
    assert message in text_, text_
    assert path.read_bytes() == data, "the file is untouched"


def test_a_text_stream_that_is_not_utf8_is_one_line_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "take.csv"
    path.write_bytes(LATIN1_NAME)
    with open(path, encoding="utf-8", newline="") as f, pytest.raises(PneumaError) as e:
        read_motive_csv(f)
    assert str(e.value).startswith(f"cannot read the Motive CSV {path}: it is not UTF-8 text (invalid continuation ")
    assert "\n" not in str(e.value)


TOP = RigidBodyPose(1, (0.0, 0.676, 0.0), (0.0, 0.0, 0.0, 1.0))
BASE = RigidBodyPose(2, (0.0, 0.576, 0.0), (0.0, 0.0, 0.0, 1.0))
POSES = [
    [TOP, BASE, RigidBodyPose(3, (0.01, 0.25, -0.02), (0.0697565, 0.0, 0.0, 0.9975641))],
    [TOP, BASE, RigidBodyPose(3, (0.02, 0.26, -0.03), (0.1305262, 0.0, 0.0, 0.9914449))],
]


def test_the_virtual_rigs_export_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "rig.csv"
    writer = MotiveCsvWriter(path, 50.0, RIGID_BODY_NAMES)
    writer.write(1000.0, POSES[0])
    writer.write(1000.02, POSES[1])
    writer.close()
    take = read_motive_csv(path, bodies=("RB 3", "RB 1"))
    s = take.series
    assert take.info["Total Exported Frames"] == "0000000002" and take.info["Export Frame Rate"] == "50.000000"
    assert s.ids == (3, 1) and s.frame_number.tolist() == [0, 1]
    assert s.time_s.tolist() == [0.0, 0.02], "the writer's times count from its first frame"
    assert s.tracked.all()
    for k, poses in enumerate(POSES):
        assert s.position_m[k, 0].tolist() == list(poses[2].position)
        assert s.orientation_xyzw[k, 0].tolist() == pytest.approx(poses[2].orientation, abs=1e-6), "6 decimals"
        assert s.position_m[k, 1].tolist() == list(poses[0].position)


def test_the_virtual_rigs_csv_of_a_trial_matches_the_twin(native: list[str], tmp_path: Path) -> None:
    from natnet_helpers import rig, run_waveform  # the NatNet rig tests' helpers

    path = tmp_path / "trial.csv"
    with rig(native, motive_csv=path) as r:
        run_waveform(r, until_s=0.9)
    s = read_motive_csv(path, bodies=("RB 3",)).series
    records = r.records
    assert len(s) == len(records), "one row per 10 ms step at 100 Hz"
    np.testing.assert_allclose(s.time_s, [(rec.sim_us - records[0].sim_us) / 1e6 for rec in records], atol=1e-9)
    for k in range(0, len(s), 7):
        x, y, z = records[k].tip_pos
        w, qx, qy, qz = records[k].tip_quat
        np.testing.assert_allclose(s.position_m[k, 0], (x, z, -y), atol=1e-6)  # Motive: Y up
        np.testing.assert_allclose(s.orientation_xyzw[k, 0], (qx, qz, -qy, w), atol=1e-6)
