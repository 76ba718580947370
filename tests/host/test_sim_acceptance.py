"""Acceptance tests of the virtual rig: the Mega image on the twin for a whole waveform period, and
the native and simavr boards against each other on the same trial.

A trial (tests/host/sim_helpers.py) is scheduled on simulated time: the client connects at 0.1 s,
starts the paper's circular waveform (10 psi, T = 10 s) at device time 0.5 s, pings every 0.25 s
and asks for the stats at 10.6 s (5 s for the p1p2p5 model's), every command sent from the rig's
own loop at its device time.
So both backends get the same commands at the same device times and the same twin (sealed, P0 =
2 psi, seed 5) from the same simulated time on, whatever this process's timing.

Expected values come from the paper and the shared documents, not from the firmware: the DAC
codes from Eq. 4 with Table 1's phases at 136.5 codes/psi (shared/calibration.md), the ADC counts
from the twin's pouch pressures through 0.5-4.5 V over 0-30 psi at 187.5 uV per count
(``expected_counts`` of test_sim_rig), θ̂ from the numpy emulation of shared/readout_format.md §3
written out below, with the model read from the header the boards were built with and its hash
checked by tools/simavr/readout_ref.py (§6).

The readout tests use boards built against test weights (tools/sim_testweights.py: ``all5``, all
five sensors x 20 lags, and ``p1p2p5``), which stay the same when the checked-in default header is
trained again on another fixture. Every test skips, saying why, when its boards cannot be built.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from pneumarc import wire
from pneumarc.errors import PneumaError
from pneumarc.sim.board import board_command
from sim_helpers import Trial, circular_trial, expected_counts, run_trial

REPO = Path(__file__).resolve().parents[2]
STATUS = wire.FLAGS["status"]
WAVEFORM_ACTIVE = int(STATUS.waveform_active)
READOUT_WARMING = int(STATUS.readout_warming)
READOUT_SATURATED = int(STATUS.readout_saturated)
TICK_TROUBLE = int(STATUS.tick_late | STATUS.tick_overrun | STATUS.tick_missed)
TICK_US = 10_000
PMAX_PSI = 10.0
PERIOD_S = 10.0
CODES_PER_PSI = 136.5  # 4095 codes / 30 psi at the default calibration (shared/calibration.md)
PHASES = (0.0, 2 * math.pi / 3, 4 * math.pi / 3)  # Table 1, circular: segments 2, 3, 4
START_S, END_S = 0.5, 10.6  # the waveform from 0.5 s; 10.6 s of telemetry, a whole period of the waveform
TRIAL = circular_trial(
    START_S, END_S, ping_every_s=0.25, pmax_mpsi=round(PMAX_PSI * 1000), period_ms=round(PERIOD_S * 1000)
)
# The p1p2p5 model's trials only feed the readout comparisons: half the length, half the wall time.
SHORT_TRIAL = circular_trial(
    START_S, 5.0, ping_every_s=0.25, pmax_mpsi=round(PMAX_PSI * 1000), period_ms=round(PERIOD_S * 1000)
)


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


READOUT_REF = _load("readout_ref", REPO / "tools" / "simavr" / "readout_ref.py")
TESTWEIGHTS = _load("sim_testweights", REPO / "tools" / "sim_testweights.py")


# --- the readout, as shared/readout_format.md documents it ------------------------------------


@dataclass(frozen=True)
class HeaderModel:
    """A weights header read back as numbers (not through the generator that wrote it)."""

    sensors: list[int]
    lags: int
    centres: list[int]
    weights: np.ndarray  # (m, L)
    bias: int
    shift: int
    hash: int


def read_header(path: Path) -> HeaderModel:
    text = path.read_text()

    def scalar(name: str) -> int:
        m = re.search(rf"\b{name} = (-?(?:0x[0-9A-Fa-f]+|\d+))u?;", text)
        assert m, f"{path}: no {name}"
        return int(m[1], 0)

    def array(name: str) -> list[int]:
        m = re.search(rf"\b{name}\[[^=]*\] = \{{(.*?)\}};", text, re.S)
        assert m, f"{path}: no {name}"
        return [int(v) for v in re.findall(r"-?\d+", m[1])]

    assert re.search(r"^#define PNEUMARC_WEIGHTS_FORMAT 2$", text, re.M), f"{path}: not weights format v2"
    sensors, lags = array("kReadoutSensors"), scalar("kReadoutLags")
    weights = np.array(array("kReadoutWeights"), dtype=np.int64).reshape(len(sensors), lags)
    return HeaderModel(
        sensors,
        lags,
        array("kReadoutCentreCounts"),
        weights,
        scalar("kReadoutBias"),
        scalar("kReadoutShift"),
        scalar("kReadoutWeightsHash"),
    )


def readout(raw, sensors, centres, W, bias, shift):
    """shared/readout_format.md §3, as written there: raw (T, 5) int16 counts from a reset on ->
    (theta_mdeg, warming, saturated), each (T,)."""
    W = np.asarray(W, dtype=np.int64)  # (m, L)
    m, L = W.shape
    d = np.clip(np.asarray(raw, dtype=np.int64)[:, sensors], 0, 32767) - np.asarray(centres, dtype=np.int64)
    T = d.shape[0]
    padded = np.vstack([np.zeros((L - 1, m), dtype=np.int64), d])  # d = 0 before the first tick
    acc = np.zeros(T, dtype=np.int64)
    for k in range(L):  # lag k: d(t - k)
        acc += padded[L - 1 - k : L - 1 - k + T] @ W[:, k]  # exact: |acc| < 2^39
    y = acc + np.int64(bias)
    if shift > 0:
        y = (y + np.int64(1 << (shift - 1))) >> np.int64(shift)  # arithmetic shift = floor
    theta = np.clip(y, -(2**31), 2**31 - 1)
    return theta.astype(np.int32), np.arange(1, T + 1) < L, theta != y


def test_the_emulation_is_the_documented_readout() -> None:
    """The numpy above against the plain-integer reference, on counts that hit the clamp, the
    int32 saturation and rounding ties (half up: -2.5 -> -2, 2.5 -> 3)."""
    rng = np.random.default_rng(7)
    raw = rng.integers(-300, 32768, size=(40, 5))
    raw[3] = (-5, 0, 32767, 1, 2)
    W = rng.integers(-32768, 32768, size=(3, 6))
    cases = [
        ((0, 2, 4), [100, 0, 32767], W, 12345, 3),
        ((0, 2, 4), [0, 0, 0], W, 2**45, 0),
        ((1, 3, 4), [5, 6, 7], W, -(2**45), 30),
    ]
    for sensors, centres, weights, bias, shift in cases:
        got = readout(raw, sensors, centres, weights, bias, shift)
        ref = READOUT_REF.run(sensors, 6, centres, weights.tolist(), bias, shift, raw.tolist())
        assert [(int(t), bool(w), bool(s)) for t, w, s in zip(*got, strict=True)] == ref
    assert any(readout(raw, *cases[1][:2], W, 2**45, 0)[2]), "saturation was exercised"
    zero = np.zeros((1, 5), dtype=np.int64)
    for bias, quarter_units in ((10, 3), (-10, -2), (-11, -3)):  # 2.5 -> 3, -2.5 -> -2, -2.75 -> -3
        assert readout(zero, [0], [0], [[1]], bias, 2)[0].tolist() == [quarter_units]


# --- boards -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def avr_default() -> list[str]:
    try:
        return board_command("avr")
    except PneumaError as e:
        pytest.skip(f"the simavr board or the Mega image cannot be built here: {e}")


@functools.cache
def _boards_with_test_weights(model: str):
    try:
        return TESTWEIGHTS.build(model)
    except TESTWEIGHTS.BuildError as e:
        return e


def board_with_test_weights(model: str, backend: str) -> list[str]:
    boards = _boards_with_test_weights(model)
    if isinstance(boards, Exception):
        pytest.skip(
            f"the boards with test weights {model!r} cannot be built here "
            f"(python3 tools/sim_testweights.py --build): {boards}"
        )
    return boards.native if backend == "native" else boards.avr


@functools.cache
def _trial(model: str, backend: str) -> Trial:
    return run_trial(board_with_test_weights(model, backend), backend, TRIAL if model == "all5" else SHORT_TRIAL)


def trial(model: str, backend: str) -> Trial:
    board_with_test_weights(model, backend)  # skips, outside the cache, when the board cannot be built
    return _trial(model, backend)


# --- 1. the Mega image on the twin for a whole period ------------------------------------------


def eq4_codes(t_s: float) -> tuple[float, ...]:
    """Eq. 4, circular (Table 1), as DAC codes: 136.5 codes/psi x p_max/2 (1 + sin(2 pi f t + phi))."""
    return tuple(CODES_PER_PSI * PMAX_PSI / 2 * (1 + math.sin(2 * math.pi * t_s / PERIOD_S + phi)) for phi in PHASES)


def first_active(tel: list[wire.Frame]) -> int:
    return next(i for i, f in enumerate(tel) if f.fields["status"] & WAVEFORM_ACTIVE)


def check_counts_follow_the_twin(t: Trial) -> None:
    """Every count is the twin's pouch pressure of the step its conversion started in. The tick
    grid starts a fraction of a step after the reset; a pouch converted after the step's end (the
    round takes up to info acquisition_us, and the simavr board's clock runs ~1.1 ms behind
    simulated time) sees the next step's pressures."""
    tel, plant = t.telemetry, t.plant_at()
    phase = tel[0].time_us % TICK_US
    crosses = phase + t.info.fields["acquisition_us"] + 1_000 > TICK_US
    for f in tel:
        step = f.time_us - phase
        now = [expected_counts(p) for p in plant[step].reservoir_psi]
        later = [expected_counts(p) for p in plant[step + TICK_US].reservoir_psi] if crosses else now
        got = f.fields["adc_counts"]
        assert all(c in (a, b) for c, a, b in zip(got, now, later, strict=True)), (f.time_us, got, now, later)
    counts = np.array([f.fields["adc_counts"] for f in tel])
    assert (counts.max(0) - counts.min(0)).min() > 3, "every pouch moved: the comparison is not of constants"


def test_the_mega_image_runs_a_whole_period_on_the_twin(avr_default: list[str]) -> None:
    t = run_trial(avr_default, "avr", TRIAL)
    frames, tel = t.frames, t.telemetry
    assert [f.type for f in frames[:2]] == ["event", "info"]
    assert frames[0].fields["code"] == wire.EventCode.boot and frames[0].fields["arg"] == 0  # configuration ok
    assert t.info.fields["board"] == wire.Board.megaatmega2560 and t.info.fields["tick_hz"] == 100

    # Every frame valid, none missing: the link's counters, and the seq numbers themselves.
    assert t.link.error_count == 0 and t.link.dropped_bytes == 0, t.link
    assert t.link.seq_gaps == 0 and t.link.duplicates == 0 and t.link.reboots == 0, t.link
    assert all((b.seq - a.seq) % wire.SEQ_MODULUS == 1 for a, b in zip(frames, frames[1:], strict=False))

    # Exactly one telemetry frame per 10 ms tick: 100 in each simulated second from the first tick
    # (the grid starts after begin()'s boot work, the bus scan and the weights check, on the next
    # multiple of the period).
    times = np.array([f.time_us for f in tel])
    assert times[0] % TICK_US == 0 and times[0] <= 3 * TICK_US, f"first tick at {times[0]} us"
    assert times[-1] >= 10_500_000, "at least 10 s of telemetry"
    assert np.all(np.diff(times) == TICK_US)
    per_second = [
        int(np.sum((times >= times[0] + s * 1_000_000) & (times < times[0] + (s + 1) * 1_000_000))) for s in range(10)
    ]
    assert per_second == [100] * 10

    # The waveform: Eq. 4 within one code, from the first frame that says it runs, for a whole period.
    i0 = first_active(tel)
    t0 = tel[i0].time_us
    assert all(f.fields["dac_code"] == (0, 0, 0) for f in tel[:i0]), "zeros before the start"
    assert START_S * 1e6 <= t0 <= START_S * 1e6 + 2 * TICK_US
    running = tel[i0:]
    assert len(running) >= PERIOD_S * 100
    for f in running:
        assert f.fields["status"] & WAVEFORM_ACTIVE
        exact = eq4_codes((f.time_us - t0) / 1e6)
        assert all(abs(c - round(e)) <= 1 for c, e in zip(f.fields["dac_code"], exact, strict=True)), (f.time_us, f)
    seg2 = [f.fields["dac_code"][0] for f in running]
    assert min(seg2) <= 1 and max(seg2) >= 1364, "the whole swing, 0 to 10 psi"

    check_counts_follow_the_twin(t)

    # On time: no late, overrun or missed tick, in any frame or counter; every command answered.
    assert not [f.time_us for f in tel if f.fields["status"] & TICK_TROUBLE]
    assert all(f.fields["faults"] == 0 for f in tel)
    stats = [f.fields for f in frames if f.type == "stats"]
    assert len(stats) >= 10 and stats[-1]["ticks"] >= len(tel)
    for s in stats:
        assert s["ticks_late"] == s["ticks_overrun"] == s["ticks_missed"] == 0, s
        assert s["tx_dropped"] == s["host_timeouts"] == 0, s
        assert s["rx_crc_errors"] == s["rx_framing_errors"] == s["rx_length_errors"] == s["rx_type_errors"] == 0, s
    assert stats[-1]["rx_frames"] == len(TRIAL)
    acked = sorted(f.fields["cmd_seq"] for f in frames if f.type == "ack")
    assert acked == [c.seq for c in t.sent if c.type != "get_stats"]
    assert not [f for f in frames if f.type == "error"]


# --- 2. native against simavr, bit for bit -------------------------------------------------------

MODELS = ("all5", "p1p2p5")
BACKENDS = ("native", "avr")


def header_model(model: str) -> HeaderModel:
    return read_header(TESTWEIGHTS.header_path(next(s for s in TESTWEIGHTS.SPECS if s.name == model)))


def test_the_test_headers_are_what_their_generator_writes() -> None:
    for spec in TESTWEIGHTS.SPECS:
        assert TESTWEIGHTS.header_path(spec).read_text() == TESTWEIGHTS.render(spec), (
            f"regenerate with `python3 tools/sim_testweights.py`: {spec.name}"
        )
    all5 = header_model("all5")
    assert all5.sensors == [0, 1, 2, 3, 4] and all5.weights.shape == (5, 20) and all5.shift == 12
    assert all5.bias != 0 and np.count_nonzero(all5.weights) == all5.weights.size


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model", MODELS)
def test_the_boards_run_the_test_weights(model: str, backend: str) -> None:
    """The include override took: the info frame reports the test header's hash, which is the
    CRC of the header's numbers (§6), and the start-up check accepted it (boot arg 0, waveform ran)."""
    h = header_model(model)
    assert h.hash == READOUT_REF.model_hash(h.sensors, h.lags, h.centres, h.weights.tolist(), h.bias, h.shift)
    t = trial(model, backend)
    info = t.info.fields
    assert info["weights_hash"] == h.hash, f"0x{info['weights_hash']:08X}: the board was built with another header"
    assert info["readout_lags"] == h.lags and info["readout_sensor_mask"] == sum(1 << s for s in h.sensors)
    assert t.frames[0].fields["code"] == wire.EventCode.boot and t.frames[0].fields["arg"] == 0
    assert not [f for f in t.frames if f.type == "error"] and first_active(t.telemetry) > 0


def test_dac_codes_are_the_same_tick_for_tick() -> None:
    native, avr = (trial("all5", b).telemetry for b in BACKENDS)
    a, b = first_active(native), first_active(avr)
    codes_native = [f.fields["dac_code"] for f in native[a:]]
    codes_avr = [f.fields["dac_code"] for f in avr[b:]]
    n = min(len(codes_native), len(codes_avr))
    assert n >= PERIOD_S * 100, "a whole period compared"
    diff = [k for k in range(n) if codes_native[k] != codes_avr[k]]
    assert not diff, (
        f"{len(diff)} ticks differ, the first at waveform tick {diff[0]}: "
        f"native {codes_native[diff[0]]}, avr {codes_avr[diff[0]]}"
    )


def streamed(t: Trial) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(counts (T, 5), theta, warming, saturated) of every telemetry frame since the reset."""
    tel = t.telemetry
    assert t.link.seq_gaps == 0 and t.link.error_count == 0, "every tick's frame is there"
    assert np.all(np.diff([f.time_us for f in tel]) == TICK_US), "one frame per tick from the first on"
    status = np.array([f.fields["status"] for f in tel])
    return (
        np.array([f.fields["adc_counts"] for f in tel]),
        np.array([f.fields["theta_mdeg"] for f in tel]),
        (status & READOUT_WARMING) != 0,
        (status & READOUT_SATURATED) != 0,
    )


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model", MODELS)
def test_theta_is_the_documented_readout_of_the_streamed_counts(model: str, backend: str) -> None:
    h = header_model(model)
    counts, theta, warming, saturated = streamed(trial(model, backend))
    want, want_warming, want_saturated = readout(counts, h.sensors, h.centres, h.weights, h.bias, h.shift)
    bad = np.flatnonzero(theta != want)
    assert bad.size == 0, (
        f"{bad.size} of {theta.size} frames differ, the first at tick {bad[0] + 1}: "
        f"{theta[bad[0]]} mdeg, emulated {want[bad[0]]}"
    )
    assert np.array_equal(warming, want_warming) and warming[: h.lags - 1].all() and not warming[h.lags - 1 :].any()
    assert np.array_equal(saturated, want_saturated) and not saturated.any()
    assert len(np.unique(theta)) > 30, "θ̂ moved with the counts: the comparison is not of a constant"


def test_theta_is_the_same_where_the_count_histories_are() -> None:
    """Tick k after the reset is in the same plant step on both boards (the two resets are at the
    same simulated time). Where the selected pouches' counts of the last L ticks agree, θ̂ must.
    The simavr board samples P3 and P4 a step later than the native one (see p1p2p5 in
    tools/sim_testweights.py), so this is the P1, P2, P5 model; with all five, no window agrees."""
    h = header_model("p1p2p5")
    native, avr = trial("p1p2p5", "native"), trial("p1p2p5", "avr")
    (cn, tn, _, _), (ca, ta, _, _) = streamed(native), streamed(avr)
    n = min(len(tn), len(ta))
    steps = [np.array([f.time_us for f in t.telemetry[:n]]) // TICK_US for t in (native, avr)]
    assert np.array_equal(*steps), "tick k is in the same plant step on both boards"
    same = np.all(cn[:n, h.sensors] == ca[:n, h.sensors], axis=1)
    window = np.array([same[max(0, k - h.lags + 1) : k + 1].all() for k in range(n)])
    assert window.sum() >= 100, f"only {window.sum()} of {n} windows agree: the comparison would prove little"
    assert np.array_equal(tn[:n][window], ta[:n][window])
    assert len(np.unique(tn[:n][window])) > 10


def test_a_trial_does_not_depend_on_the_host_timing() -> None:
    """The native board's trials with the two test models, run at different moments and wall-clock
    speeds, see the same DAC codes and counts at the same device times: the readout feeds nothing
    back, and the native board's clock charges bus time only, so its tick grid is the same with
    either model. (On simavr the start-up hash of the weights, 4 ms for 100 terms, moves the grid.)"""
    a, b = (trial(model, "native").telemetry for model in MODELS)
    n = min(len(a), len(b))
    assert n >= 490
    assert [(f.time_us, f.fields["dac_code"], f.fields["adc_counts"]) for f in a[:n]] == [
        (f.time_us, f.fields["dac_code"], f.fields["adc_counts"]) for f in b[:n]
    ]
