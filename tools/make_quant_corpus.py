"""Writes the quantisation corpus's synthetic trials: the worst-conditioned readouts we could construct.

    python3 tools/make_quant_corpus.py [--out tests/host/data/quant_corpus] [--check]

Each case is a 28 s trial (10 s margins leave 8 s: about 550 train and 240 test samples of
5 pouches x 20 lags) built so that the paper's ridge readout is hard to put in int16 weights:
collinear lags (sample-and-hold, very smooth pouches, five pouches that move as one), a θ that
follows the pouches' rate of change (large weights of opposite sign on adjacent lags), large
offsets (pouches near the top of the ADC range, θ far from 0), and tiny and huge θ ranges.
Seeded: the same files every run. ``--check`` exits 1 unless the committed files are what this
writes (tests/host/test_quant_corpus.py runs it). The corpus is described in its README.md.
"""

from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
from pathlib import Path

import numpy as np

from pneumarc.calibration import Calibration
from pneumarc.trial import TrialWriter

TICK_S = 0.01
SECONDS = 28.0
OUT = Path(__file__).resolve().parents[1] / "tests" / "host" / "data" / "quant_corpus"


def _lowpass(x: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
    """First-order lag of each column of ``x`` with time constants ``tau_s``."""
    a = np.exp(-TICK_S / np.asarray(tau_s))
    out, state = np.empty_like(x), x[0].copy()
    for j in range(len(x)):
        state = a * state + (1 - a) * x[j]
        out[j] = state
    return out


def _drive(n: int, g: np.random.Generator, period_s: float = 10.0) -> np.ndarray:
    """Three-phase circular excitation (the paper's Eq. 4) plus a slow random wander, (n, 3) in 0..1."""
    t = np.arange(n) * TICK_S
    u = 0.5 * (1 + np.sin(2 * np.pi * t[:, None] / period_s + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])))
    wander = _lowpass(g.normal(0, 1, size=(n, 3)), np.full(3, 1.5))
    return u + 0.3 * wander / max(float(np.std(wander)), 1e-9)


def _pouches(
    n: int,
    g: np.random.Generator,
    lo: float,
    hi: float,
    tau_s: tuple[float, float],
    same: bool = False,
    noise: float = 2.0,
) -> np.ndarray:
    """Pouch counts (n, 5) spanning about lo..hi: low-passed mixes of the drive, plus noise (counts)."""
    mix = np.full((3, 5), 1 / 3) if same else g.uniform(0.1, 1.0, size=(3, 5))
    raw = _lowpass(_drive(n, g) @ mix, g.uniform(*tau_s, size=5))
    raw = (raw - raw.min(axis=0)) / np.ptp(raw, axis=0)
    return np.clip(np.round(lo + (hi - lo) * raw + g.normal(0, noise, size=raw.shape)), 0, 32767)


def _theta(
    counts: np.ndarray,
    g: np.random.Generator,
    offset_deg: float,
    span_deg: float,
    rate: float = 0.0,
    noise: float = 0.02,
) -> np.ndarray:
    """θ: a lagged mix of the pouches scaled to ``span_deg``, plus ``rate`` x its rate of change."""
    z = (counts - counts.mean(axis=0)) / counts.std(axis=0)
    s = _lowpass((z @ g.normal(0, 1, size=5))[:, None], np.full(1, 0.15))[:, 0]
    s = (s - s.mean()) / np.ptp(s)
    ds = np.concatenate([[0.0], np.diff(s)]) / TICK_S * 0.3  # 0.3 s of the rate: comparable to s
    theta = offset_deg + span_deg * (s + rate * ds + 0.3 * s**2)
    return theta + g.normal(0, noise * span_deg, size=len(theta))


def _hold(x: np.ndarray, every: int) -> np.ndarray:
    """Sample-and-hold: each value repeated for ``every`` rows (the lab's pouch readings repeat ~17 rows)."""
    return x[(np.arange(len(x)) // every) * every]


def cases() -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """name -> (what it is, counts (n, 5), θ (n,))."""
    n = int(round(SECONDS / TICK_S))
    out = {}
    g = np.random.default_rng(101)
    c = _pouches(n, g, 3000, 30000, (0.1, 0.4))
    out["rate_wide_swing"] = (
        "θ follows the pouches' rate of change (large weights of opposite sign on adjacent "
        "lags) while the pouches swing over most of the ADC range (|d| up to 14,000)",
        c,
        _theta(c, g, 10.0, 40.0, rate=1.5),
    )
    g = np.random.default_rng(102)
    c = _pouches(n, g, 2900, 5900, (0.1, 0.3))
    theta = _theta(c, g, 3.0, 9.0, rate=0.5, noise=0.005)
    out["hold17_collinear"] = (
        "pouch readings held for 17 ticks (as in the lab's logs), θ from the pressures "
        "between the readings: most adjacent lags are identical",
        _hold(c, 17),
        theta,
    )
    g = np.random.default_rng(108)
    c = _pouches(n, g, 3000, 12000, (0.2, 0.6), noise=0.3)
    c = np.clip(c + np.round(np.linspace(0, 6000, n))[:, None], 0, 32767)  # a slow creep: test beyond training
    out["drift_beyond_training"] = (
        "pouches creeping 6,000 counts over the trial: the test windows lie beyond "
        "the training ones (|d| up to 12,000 from the centres)",
        c,
        _theta(c, g, 20.0, 30.0, rate=2.0, noise=0.005),
    )
    g = np.random.default_rng(103)
    c = _pouches(n, g, 4000, 9000, (1.5, 2.5), same=True, noise=1.0)
    out["smooth_five_as_one"] = (
        "very smooth pouches that move as one (tau 1.5-2.5 s, 1 count of noise): lags and sensors all nearly collinear",
        c,
        _theta(c, g, 5.0, 20.0, rate=1.0, noise=0.01),
    )
    g = np.random.default_rng(104)
    c = _pouches(n, g, 30500, 32600, (0.1, 0.5))
    out["top_of_range_far_theta"] = (
        "pouches at 30,500-32,600 counts (near the clamp) and θ far from 0 (80-83 deg)",
        c,
        _theta(c, g, 80.0, 3.0, rate=1.0),
    )
    g = np.random.default_rng(105)
    c = _pouches(n, g, 3500, 7000, (0.1, 0.5))
    out["tiny_theta"] = (
        "a θ range of about 1 deg, 0.05 deg rms on the test samples (the smallest for which a "
        "readout in whole millidegrees can meet +0.1 % NMSE: see README.md)",
        c,
        _theta(c, g, 1.0, 1.0, rate=1.0, noise=0.03),
    )
    g = np.random.default_rng(106)
    c = _pouches(n, g, 3000, 4500, (0.1, 0.5))
    out["huge_theta"] = (
        "θ over 300 deg from a 1,500-count pouch swing (large weights, low shift)",
        c,
        _theta(c, g, 0.0, 300.0, rate=1.0),
    )
    g = np.random.default_rng(107)
    c = _pouches(n, g, 3000, 25000, (0.1, 0.5))
    c[:, 2] = np.round(5000 + (c[:, 2] - 3000) * 60 / 22000 + g.normal(0, 0.3, size=n))  # P3 swings 60 counts
    z3 = (c[:, 2] - c[:, 2].mean()) / c[:, 2].std()
    theta = 4.0 + 3.0 * _lowpass(z3[:, None], np.full(1, 0.1))[:, 0] + 0.02 * g.normal(0, 1, size=n)
    out["one_pouch_tiny_swing"] = (
        "θ follows P3, which swings 60 counts, while the other pouches swing 22,000: "
        "P3's weights set the shift for all",
        c,
        theta,
    )
    g = np.random.default_rng(109)
    c = _pouches(n, g, 2950, 5650, (0.3, 0.8), noise=0.5)
    theta = _theta(c, g, 4.0, 8.0, rate=0.5, noise=0.01)
    out["psi_three_decimals"] = (
        "a log as the lab's logger writes it: pressures only (no counts), in psi to 3 "
        "decimals, held for 5 ticks: train with --calibration nominal",
        _hold(c, 5),
        theta,
    )
    return out


def write(folder: Path) -> list[Path]:
    """Writes every case as a trial in ``folder``; returns the files written."""
    cal = Calibration.nominal(0)
    written = []
    for name, (what, counts, theta) in cases().items():
        meta = {
            "source": {"kind": "synthetic", "script": "tools/make_quant_corpus.py", "case": name, "description": what},
            "calibration": cal.to_dict(),
        }
        w = TrialWriter(folder / name, meta, bodies=(), overwrite=True, flush_every_s=1e9)
        psi, psi_only = cal.counts_to_psi(counts), name.startswith("psi_")
        if psi_only:  # psi only, rounded as a logger would print them
            psi = np.round(psi, 3)
        for j in range(len(theta)):
            w.write_tick(
                {
                    "t_s": j * TICK_S,
                    "device_time_us": j * 10_000,
                    "seq": j % 65536,
                    **(
                        {f"p{i + 1}_psi": psi[j, i] for i in range(5)}
                        if psi_only
                        else {f"count_{i + 1}": int(counts[j, i]) for i in range(5)}
                    ),
                    "theta_deg": theta[j],
                    "mocap_valid": 1,
                }
            )
        w.close(True, "done")
        written += [w.paths.csv, w.paths.meta, w.paths.mocap]
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--check", action="store_true", help="exit 1 unless --out holds what this script writes")
    args = ap.parse_args(argv)
    if not args.check:
        args.out.mkdir(parents=True, exist_ok=True)
        for p in write(args.out):
            print(f"wrote {p}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        differ = [
            p.name
            for p in write(Path(tmp))
            if not (args.out / p.name).is_file() or not filecmp.cmp(p, args.out / p.name, shallow=False)
        ]
    if differ:
        print(f"{args.out}: not what tools/make_quant_corpus.py writes: {', '.join(differ)}", file=sys.stderr)
        return 1
    print(f"{args.out} is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
