"""The readout's training range (shared/readout_format.md §8) on the host: taken from the training
samples, carried through the header and model.json, emulated as the firmware flags it, looked up
by weights hash, and shown by host monitor.

Expected values are written from the rule in §8 (a tick is out when a checked pouch's clamped count
is below its minimum or above its maximum, bounds inclusive; the flag holds for L ticks) and from
shared/calibration.md's nominal conversion, worked out by hand in the comments.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from pneumarc import wire
from pneumarc.calibration import Calibration
from pneumarc.cli import main
from pneumarc.errors import PneumaError
from pneumarc.record.monitor import Snapshot, TerminalView, _theta_hat_note
from pneumarc.record.readout_provenance import describe, find_readout, metadata, outside_note
from pneumarc.train import generate_header, load, parse_header, save, train
from pneumarc.train.dataset import TrialSamples
from pneumarc.train.fixed import FixedModel, emulate_range_flag
from pneumarc.train.header import render_header
from pneumarc.train.input_range import InputRange, covered_rows, margin_counts, training_range

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "shared" / "fixtures" / "vrig_sealed_p2_circular"
GOLDEN = REPO / "shared" / "golden" / "range_check.tsv"
OUT_BIT = int(wire.Status.readout_out_of_range)

# P2 in 1000..2000, P4 in 5..30000 (the firmware test's range, tests/firmware/test_range_check)
RANGE = InputRange((1, 3), (1000, 5), (2000, 30000))


def _golden() -> list[tuple[str, dict[str, list[int]]]]:
    """shared/golden/range_check.tsv: (name, fields), the cases the firmware's test reads too."""
    out = []
    for line in GOLDEN.read_text(encoding="utf-8").splitlines():
        if not line or line.startswith("#"):
            continue
        name, fields = line.split("\t")
        out.append(
            (
                name,
                {
                    k: [int(v) for v in vals.split(",")]
                    for k, _, vals in (item.partition("=") for item in fields.split(" "))
                },
            )
        )
    return out


GOLDEN_CASES = _golden()


def test_the_golden_file_has_its_cases() -> None:
    assert len(GOLDEN_CASES) >= 10 and sum(len(f["flagged"]) for _, f in GOLDEN_CASES) >= 50


@pytest.mark.parametrize(("name", "f"), GOLDEN_CASES, ids=[n for n, _ in GOLDEN_CASES])
def test_every_golden_case_gives_its_masks_and_flags_tick_by_tick(name: str, f: dict[str, list[int]]) -> None:
    raw = np.array(f["raw"]).reshape(-1, 5)
    flag, below, above = emulate_range_flag(f["pouches"], f["min"], f["max"], raw, f["hold"][0])
    bits = 1 << np.arange(5)
    assert flag.astype(int).tolist() == f["flagged"]
    assert (below @ bits).tolist() == f["below"] and (above @ bits).tolist() == f["above"]


def test_the_range_object_flags_as_the_function_does() -> None:
    raw = np.array([(0, 999, 0, 100, 0), (0, 1500, 0, 100, 0), (0, 1500, 0, 100, 0), (0, 1500, 0, 100, 0)])
    flag, below, _ = RANGE.flags(raw, lags=3)
    assert flag.tolist() == [True, True, True, False] and below[0].tolist() == [False, True, False, False, False]
    assert RANGE.outside((0, 999, 0, 30001, 0)) == ["P2 below", "P4 above"] and RANGE.outside((0,) * 5)[0] == "P2 below"


@pytest.mark.parametrize(
    ("raw", "lags", "message"),
    [
        (np.zeros((4, 4)), 3, "expected (ticks, 5) by pouch"),
        (np.full((2, 5), 0.5), 3, "counts must be integers"),
        (np.full((2, 5), 40000), 3, "ADS1115 counts are int16"),
        (np.zeros((2, 5), dtype=int), 0, "expected 1..102 lags"),
    ],
)
def test_bad_counts_are_one_line_errors(raw, lags: int, message: str) -> None:
    with pytest.raises(PneumaError, match=re.escape(message)) as e:
        emulate_range_flag((1,), (0,), (10,), raw, lags)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("lo", "hi", "margin"),
    [
        (4506, 4548, 11),  # span 42: ceil(42 / 4) = 11
        (100, 132, 8),  # span 32: 32 / 4 = 8, the floor
        (100, 133, 9),  # span 33: ceil(8.25) = 9
        (500, 500, 8),  # a constant channel still gets 8 counts
        (0, 32767, 8192),  # ceil(32767 / 4)
    ],
)
def test_the_margin_is_a_quarter_of_the_span_and_at_least_8_counts(lo: int, hi: int, margin: int) -> None:
    assert margin_counts(lo, hi) == margin


def test_the_checked_range_stays_within_what_an_adc_input_can_give() -> None:
    r = InputRange.from_trained((0, 4), (3, 4000), (40, 32760))  # margins 10 and 7191
    assert r.min_counts == (0, 0) and r.max_counts == (50, 32767)
    assert r.trained_min == (3, 4000) and r.trained_max == (40, 32760)


def _samples(signals: list[list[float]], idx: list[int], n_train: int, lags: int) -> TrialSamples:
    s = np.array(signals, dtype=float)
    return TrialSamples("synthetic", s, np.array(idx), np.zeros(len(idx)), n_train, lags)


def test_the_range_covers_every_lag_of_the_training_samples_and_nothing_else() -> None:
    # 10 rows of 2 sensors, L = 3, samples end at rows 2..9, the first 4 (rows 2..5) train: rows
    # 0..5 are their lags. Row 0 holds the lowest count, row 5 the highest; rows 6..9 (test only)
    # hold more extreme ones, which must not count.
    rows = [
        [100, 500],
        [110, 510],
        [120, 520],
        [130, 530],
        [140, 540],
        [150, 590],
        [10, 900],
        [999, 1],
        [120, 520],
        [120, 520],
    ]
    assert covered_rows(np.array([2, 3, 4, 5]), 3, 10).tolist() == [True] * 6 + [False] * 4
    r = training_range([_samples(rows, list(range(2, 10)), 4, 3)], (1, 4), "counts", None)
    assert r.trained_min == (100, 500) and r.trained_max == (150, 590)
    assert r.min_counts == (100 - 13, 500 - 23) and r.max_counts == (150 + 13, 590 + 23)  # ceil(50/4), ceil(90/4)


def test_a_gap_between_samples_leaves_its_rows_out() -> None:
    # samples end at rows 4 and 9 only (L = 2): rows 3, 4, 8, 9 are lags; row 6 is not
    rows = [[0]] * 3 + [[200], [210]] + [[0], [5000], [0]] + [[220], [230]]
    r = training_range([_samples(rows, [4, 9], 2, 2)], (0,), "counts", None)
    assert (r.trained_min, r.trained_max) == ((200,), (230,))


def test_several_trials_give_one_range_over_all_of_them() -> None:
    a = _samples([[100], [110], [120], [130]], [1, 2, 3], 2, 2)  # rows 0..2 -> 100..120
    b = _samples([[300], [310], [320], [5]], [1, 2, 3], 2, 2)  # rows 0..2 -> 300..320
    r = training_range([a, b], (2,), "counts", None)
    assert (r.trained_min, r.trained_max) == ((100,), (320,))


def test_a_psi_log_is_ranged_in_the_counts_its_calibration_quantises_with() -> None:
    # nominal (shared/calibration.md §2): counts = 2666.67 + psi / 1.40625e-3, rounded half up:
    # 1.0 psi -> 2666.67 + 711.11 = 3377.78 -> 3378; 2.0 psi -> 4088.89 -> 4089
    rows = [[1.0], [1.5], [2.0], [9.0]]
    r = training_range([_samples(rows, [1, 2, 3], 2, 2)], (0,), "psi", Calibration.nominal(0))
    assert (r.trained_min, r.trained_max) == ((3378,), (4089,))
    assert training_range([_samples(rows, [1, 2, 3], 2, 2)], (0,), "psi", None) is None  # no counts, no header


@pytest.fixture(scope="module")
def fixture_readout():
    return train([FIXTURE])


def test_training_on_the_fixture_records_its_range_and_provenance(fixture_readout) -> None:
    r = fixture_readout
    meta = json.loads(FIXTURE.with_suffix(".json").read_text())["trial"]
    t = r.trials[0]
    assert (t["topology"], t["p0_psi"], t["waveform"], t["recorded_utc"]) == (
        meta["topology"],
        meta["p0_psi"],
        meta["waveform"],
        meta["start_time_utc"],
    )
    rng = r.input_range
    assert rng is not None and rng.sensors == (0, 1, 2, 3, 4)
    counts = np.stack(_fixture_counts(), axis=1)
    # the trained range lies within the fixture's whole range, and is not wider than it
    assert all(counts[:, i].min() <= rng.trained_min[i] <= rng.trained_max[i] <= counts[:, i].max() for i in range(5))
    summary = r.summary()["input_range"]
    assert summary["min_counts"] == list(rng.min_counts) and summary["trained_max"] == list(rng.trained_max)


def _fixture_counts() -> list[np.ndarray]:
    from pneumarc.trial import read_trial

    t = read_trial(FIXTURE)
    return [np.asarray(t.ticks[f"count_{i}"], dtype=float) for i in range(1, 6)]


def test_the_fixtures_own_test_part_is_in_range_and_a_1_psi_shift_is_not(fixture_readout) -> None:
    rng, lags = fixture_readout.input_range, fixture_readout.fixed.lags
    counts = np.stack(_fixture_counts(), axis=1).astype(np.int64)
    n = len(counts)
    test_part = counts[int(0.75 * n) : int(0.85 * n)]  # within the held-out 30 %, inside the 10 s margins
    flag, _, _ = rng.flags(test_part, lags)
    print(f"\nfixture's held-out part: {100 * flag.mean():.2f} % of {len(flag)} ticks flagged")
    assert flag.mean() < 0.02
    shifted, _, above = rng.flags(test_part + 711, lags)  # +1 psi: 711 counts (1.40625 mpsi each)
    assert shifted.all() and above[:, 0].all()


def test_the_header_carries_the_range_and_gives_it_back(fixture_readout, tmp_path) -> None:
    text = generate_header(fixture_readout)
    assert "#define PNEUMARC_READOUT_HAS_RANGE 1" in text
    parsed = parse_header(text)
    rng = fixture_readout.input_range
    assert parsed.input_range == InputRange(rng.sensors, rng.min_counts, rng.max_counts)
    assert len(parsed.provenance) == 1 and parsed.provenance[0].startswith(f"{fixture_readout.trials[0]['name']} (")
    assert "topology sealed, P0 2 psi, waveform circular" in parsed.provenance[0]
    save(fixture_readout, tmp_path / "model.json")
    back = load(tmp_path / "model.json")
    assert back.input_range == rng and generate_header(back) == text


def test_a_header_without_a_range_has_none() -> None:
    m = FixedModel.of([0], 1, [100], [[1]], 0, 0)
    parsed = parse_header(render_header(m, "// test weights", trained=False))
    assert parsed.input_range is None and parsed.provenance == ()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t.replace("constexpr int16_t kReadoutRangeMaxCounts", "constexpr int16_t kNothing"),
            "defines PNEUMARC_READOUT_HAS_RANGE but has no kReadoutRangeMaxCounts",
        ),
        (
            lambda t: t.replace("kReadoutRangeMinCounts[kReadoutSensorCount] = {", "kReadoutRangeMinCounts[6] = {1, "),
            "expected 5 range bounds",
        ),
        (
            lambda t: re.sub(r"(kReadoutRangeMaxCounts\[kReadoutSensorCount\] = \{)[^}]*", r"\g<1>1, 1, 1, 1, 1", t),
            "expected 0 <= min <= max",
        ),
    ],
)
def test_a_bad_range_in_a_header_is_a_one_line_error(fixture_readout, edit, message) -> None:
    with pytest.raises(PneumaError, match=message) as e:
        parse_header(edit(generate_header(fixture_readout)), "bad.h")
    assert "\n" not in str(e.value) and str(e.value).startswith("bad.h: ")


def test_a_board_is_found_by_its_hash_in_the_checkouts_headers(fixture_readout, tmp_path) -> None:
    project = tmp_path / "project"
    text = generate_header(fixture_readout)
    h = fixture_readout.fixed.hash
    (project / "firmware" / "include").mkdir(parents=True)
    (project / "build" / "flash" / "sim-native" / "include").mkdir(parents=True)
    stripped = render_header(fixture_readout.fixed, "// the same weights, no range", trained=True)
    (project / "build" / "flash" / "sim-native" / "include" / "readout_weights.h").write_text(stripped)
    (project / "build" / "flash" / "previous_readout_weights.h").write_bytes(b"\xff\xfe not a header")
    assert find_readout(h, project, environ={}) is not None  # the one without a range, found first
    (project / "firmware" / "include" / "readout_weights.h").write_text(text)
    known = find_readout(h, project, environ={})
    assert known.source == "firmware/include/readout_weights.h" and known.input_range is not None  # a range wins
    assert find_readout(h ^ 1, project, environ={}) is None
    models = tmp_path / "models" / "p2"
    models.mkdir(parents=True)
    (models / "readout_weights.h").write_text(text)
    other = find_readout(h, tmp_path / "empty", environ={"PNEUMARC_HEADERS": str(tmp_path / "models")})
    assert other is not None and other.source == str(models / "readout_weights.h")

    info = {"weights_hash": h, "readout_range_check": 1}
    lines = describe(info, known)
    assert lines[0].startswith("readout range check: on")
    assert lines[1] == f"readout provenance: firmware/include/readout_weights.h (hash 0x{h:08X}), trained on:"
    assert "P0 2 psi" in lines[2] and lines[3].startswith("  training range (counts): P1 ")
    off = describe({"weights_hash": h ^ 1, "readout_range_check": 0}, None)
    assert off[0].startswith("readout range check: OFF") and off[1].startswith("readout provenance: unknown")
    meta = metadata(info, known)
    assert meta["range_check"] is True and meta["trained_on"] == list(known.provenance)
    assert meta["input_range"]["min_counts"] == list(known.input_range.min_counts)


def test_host_monitor_says_why_theta_hat_is_not_to_be_trusted(fixture_readout, tmp_path) -> None:
    rng = InputRange((0, 1, 2, 3, 4), (10,) * 5, (20,) * 5)
    from pneumarc.record.readout_provenance import KnownReadout

    known = KnownReadout(1, "h", rng, ())
    inside, high = [15] * 5, [15, 25, 15, 15, 5]
    assert _theta_hat_note({"status": 0, "adc_counts": inside}, True, known) == ""
    assert (
        _theta_hat_note({"status": OUT_BIT, "adc_counts": high}, True, known)
        == "OUT OF TRAINING RANGE (P2 above, P5 below)"
    )
    assert (
        _theta_hat_note({"status": OUT_BIT, "adc_counts": inside}, True, known)
        == "OUT OF TRAINING RANGE (earlier in the readout's window)"
    )
    assert _theta_hat_note({"status": OUT_BIT, "adc_counts": high}, True, None) == "OUT OF TRAINING RANGE"
    assert _theta_hat_note({"status": 0, "adc_counts": high}, False, None) == "(range unchecked)"
    assert outside_note(None, high) == ""

    class Pipe:
        def __init__(self) -> None:
            self.text = ""

        def isatty(self) -> bool:
            return False

        def write(self, s: str) -> None:
            self.text += s

        def flush(self) -> None:
            pass

    out = Pipe()
    TerminalView(out)(
        Snapshot(
            1.0, (1.0,) * 5, (0.0,) * 3, 56.6, 3.7, 100.0, 100, 0, theta_hat_note="OUT OF TRAINING RANGE (P2 above)"
        )
    )
    assert "θ̂   56.60° OUT OF TRAINING RANGE (P2 above)  θ    3.70°" in out.text


def test_host_train_out_writes_the_range_into_the_model_folder(tmp_path, capsys) -> None:
    assert main(["train", str(FIXTURE), "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "model.json").read_text())["training"]
    assert doc["input_range"]["sensors"] == ["P1", "P2", "P3", "P4", "P5"]
    assert doc["trials"][0]["p0_psi"] == 2.0 and doc["trials"][0]["topology"] == "sealed"
    header = (tmp_path / "m" / "readout_weights.h").read_text()
    assert parse_header(header).input_range == InputRange(
        (0, 1, 2, 3, 4), tuple(doc["input_range"]["min_counts"]), tuple(doc["input_range"]["max_counts"])
    )
