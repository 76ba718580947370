"""Synthetic lab logs in every layout the lab's logger and cleaning scripts write, for the import tests.

Written from the lab's code (Jeevan-HM/Soft-Robotic-Arm), not from pneumarc's importer:
- main.py ``DataLogger._build_column_names`` (HDF5 era, commit 0009032): ``step_id, time, pd_A...,
  pm_A_1..4..., mocap_N_{x,y,z,qx,qy,qz,qw}, mocap_time_rel_s`` (later also ``config_seg1_psi,
  config_max_psi``); mocap NaN until the first message; attributes written as in ``_init_hdf5``.
- main.py ``th_data_exchange_high`` (CSV era): ``time, pd_A..., pm_A_1..4..., mocapN_x...`` written
  with ``np.array2string`` (padded cells such as `` 5.    ``).
- clean_data.py: the long names (``Desired_pressure_segment_N``, ``Measured_pressure_Segment_1_pouch_1..5``,
  ``mocap_rigid_body_*`` or ``Rigid_body_N_*``).
The wiring of each layout (which channel is which pouch) is the one its clean_data.py states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from pneumarc.cli import main

POSE = ("x", "y", "z", "qx", "qy", "qz", "qw")
OMEGA = 2 * math.pi * 0.1  # the paper's 0.1 Hz excitation


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b for rows of quaternions x, y, z, w."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.column_stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


@dataclass
class Rig:
    """What a synthetic rig does: rows at ``rate_hz``, pouch readings held ``hold`` rows, mocap every 2 rows."""

    rows: int = 1200
    rate_hz: float = 100.0
    hold: int = 1
    startup: int = 3  # rows of zeros before the Arduinos answer
    seed: int = 1
    mocap: str = "ok"  # "ok", "zero" (never tracked), "gaps" (tip lost on 40 % of the rows)
    t: np.ndarray = field(init=False)
    theta_deg: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.t = np.arange(self.rows) / self.rate_hz + 0.002
        self.theta_deg = 8.0 + 4.0 * np.sin(OMEGA * self.t)
        self.rng = np.random.default_rng(self.seed)

    def signal(self, role: str) -> np.ndarray:
        """One channel's psi: 'sN' sensing pouch N, 'gN' segment 2 pouch N, 'c3'/'c4' single sensors,
        'dead' (a constant offset), 'zero', 'loner' (noise only), 'cmdN' the command of segment N."""
        t, n = self.t, self.rows
        noise = self.rng.normal(0.0, 0.003, n)
        if role.startswith("s"):
            k = int(role[1:])
            v = 2.0 + 0.1 * k + (0.8 + 0.02 * k) * np.sin(OMEGA * t) + noise
        elif role.startswith("g"):
            k = int(role[1:])
            v = 3.0 + 0.1 * k + 1.5 * np.sin(OMEGA * t + 2.1) + noise
        elif role in ("c3", "c4"):
            v = 4.0 + 2.0 * np.sin(OMEGA * t + (4.2 if role == "c3" else 1.0)) + 0.4 * np.sin(7 * OMEGA * t)
        elif role == "dead":
            v = 0.33 + self.rng.normal(0.0, 0.002, n)
        elif role == "loner":
            v = 1.0 + self.rng.normal(0.0, 0.2, n)
        elif role == "zero":
            v = np.zeros(n)
        elif role.startswith("cmd"):
            seg = int(role[3:])
            v = np.full(n, 2.0) if seg == 1 else 5.0 + 5.0 * np.sin(OMEGA * t + 2 * math.pi * (seg - 2) / 3)
        else:
            raise ValueError(role)
        if not role.startswith("cmd") and self.hold > 1:
            v = v[(np.arange(n) // self.hold) * self.hold]  # the logger repeats its latest reading
        if not role.startswith("cmd"):
            v = v.copy()
            v[: self.startup] = 0.0
        return v

    def bodies(self) -> dict[int, np.ndarray]:
        """Rigid bodies 1 (fixed top), 2 (base), 3 (tip = body 1 turned theta about x), 50 Hz, (rows, 7)."""
        n = self.rows
        frame = (np.arange(n) // 2) * 2  # Motive at 50 Hz under the 100 Hz log: each frame on two rows
        h = np.radians(12.0) / 2
        q1 = np.tile([0.0, math.sin(h), 0.0, math.cos(h)], (n, 1))
        a = np.radians(self.theta_deg[frame]) / 2
        q3 = hamilton(q1, np.column_stack([np.sin(a), np.zeros(n), np.zeros(n), np.cos(a)]))
        out = {
            1: np.column_stack([np.full(n, 0.5), np.full(n, 1.23), np.full(n, 0.3), q1]),
            2: np.column_stack([np.full(n, 0.55), np.full(n, 1.13), np.full(n, 0.26), np.tile([0, 0, 0, 1.0], (n, 1))]),
            3: np.column_stack([0.6 + 0.01 * np.sin(OMEGA * self.t[frame]), np.full(n, 0.8), np.full(n, 0.3), q3]),
        }
        if self.mocap == "zero":
            out = {b: np.zeros_like(v) for b, v in out.items()}
        elif self.mocap == "gaps":
            out[3][(np.arange(n) % 100) >= 60] = 0.0  # the tip untracked 0.4 s of every second
        return out


# --- the layouts ------------------------------------------------------------------------------------

# clean_data.py (commit 17c62a3 era, ARDUINO_IDS [3, 6, 7, 8]): Segment 1 = pm_3_1..pm_3_4, pm_7_1;
# Segment 2 = pm_7_2..pm_8_2; pm_8_4 -> Segment 3, pm_8_3 -> Segment 4; pm_6_* dropped (not wired)
WIRING_3678 = {
    (3, 1): "s1",
    (3, 2): "s2",
    (3, 3): "s3",
    (3, 4): "s4",
    (7, 1): "s5",
    (7, 2): "g1",
    (7, 3): "g2",
    (7, 4): "g3",
    (8, 1): "g4",
    (8, 2): "g5",
    (8, 4): "c3",
    (8, 3): "c4",
}
# clean_data.py (experiments/cleaned_data version, ARDUINO_IDS [4, 7, 8]): pm_4_1 -> Segment 4,
# pm_4_2 -> segment 3, pm_4_3, pm_4_4, pm_7_1, pm_7_2, pm_7_3 -> Segment 1 pouches 1-5, the rest Segment 2
WIRING_478 = {
    (4, 1): "c4",
    (4, 2): "c3",
    (4, 3): "s1",
    (4, 4): "s2",
    (7, 1): "s3",
    (7, 2): "s4",
    (7, 3): "s5",
    (7, 4): "g1",
    (8, 1): "g2",
    (8, 2): "g3",
    (8, 3): "g4",
    (8, 4): "g5",
}


def raw_columns(
    rig: Rig,
    ids: list[int],
    wiring: dict[tuple[int, int], str],
    *,
    mocap: str = "mocap_N_",
    commands: bool = True,
    numbered: bool = False,
    step_id: bool = False,
    extra: tuple[str, ...] = (),
) -> dict[str, np.ndarray]:
    """The raw logger's columns in its order; channels not in ``wiring`` read 'dead'."""
    cols: dict[str, np.ndarray] = {}
    if step_id:
        cols["step_id"] = np.arange(rig.rows, dtype=float)
    cols["time"] = rig.t
    if commands:
        for i, a in enumerate(ids):
            cols[f"pd_{a}"] = rig.signal(f"cmd{i + 1}")
    k = 0
    for a in ids:
        for c in range(1, 5):
            k += 1
            cols[f"pm_{k}" if numbered else f"pm_{a}_{c}"] = rig.signal(wiring.get((a, c), "dead"))
    if numbered:
        for j in range(k + 1, 17):
            cols[f"pm_{j}"] = rig.signal("zero")
    bodies = rig.bodies()
    for b in (1, 2, 3):
        for s, v in zip(POSE, bodies[b].T, strict=True):
            name = {"mocap_N_": f"mocap_{b}_{s}", "mocapN": f"mocap{b}_{s}"}.get(mocap, "")
            cols[name or f"mocap_{7 * (b - 1) + POSE.index(s) + 1}"] = v
    if step_id:
        cols["mocap_time_rel_s"] = rig.t - 0.004
    for name in extra:
        cols[name] = np.zeros(rig.rows)
    return cols


def cleaned_columns(rig: Rig, version: str) -> dict[str, np.ndarray]:
    """A cleaned file: 'thesis' (mocap_rigid_body_*), 'rigid' (Rigid_body_N_*) or 'sep' (segment_1_2)."""
    cols: dict[str, np.ndarray] = {"time": rig.t}
    if version == "sep":
        cols["Desired_pressure_segment_1_2"] = rig.signal("cmd2")
        cols["Desired_pressure_segment_3"] = rig.signal("cmd3")
        cols["Desired_pressure_segment_4"] = rig.signal("cmd4")
        cols["Measured_pressure_Segment_4"] = rig.signal("c4")
        cols["Measured_pressure_segment_3"] = rig.signal("c3")
    else:
        for s in (1, 2, 3, 4):
            cols[f"Desired_pressure_segment_{s}"] = rig.signal(f"cmd{s}")
    for k in range(1, 6):
        cols[f"Measured_pressure_Segment_1_pouch_{k}"] = rig.signal(f"s{k}")
    for k in range(1, 6):
        cols[f"Measured_pressure_Segment_2_pouch_{k}"] = rig.signal(f"g{k}")
    if version != "sep":
        cols["Measured_pressure_Segment_3"] = rig.signal("c3")
        cols["Measured_pressure_Segment_4"] = rig.signal("c4")
    bodies = rig.bodies()
    if version == "rigid":
        for b in (1, 2, 3):
            cols.update({f"Rigid_body_{b}_{s}": v for s, v in zip(POSE, bodies[b].T, strict=True)})
    else:
        cols.update({f"mocap_rigid_body_{s}": v for s, v in zip(POSE, bodies[3].T, strict=True)})
    return cols


def write_csv(path: Path, cols: dict[str, np.ndarray], *, padded: bool = False, bom: bool = False) -> Path:
    """``cols`` as the logger writes them: '%.6f' cells, or np.array2string-style padded cells."""
    names = list(cols)
    data = np.column_stack([cols[c] for c in names])
    fmt = (lambda v: f"{v:8.4f}".rstrip("0").ljust(8)) if padded else (lambda v: f"{v:.6f}")
    lines = [",".join(names)] + [",".join(fmt(v) for v in row) for row in data]
    path.write_text(("\ufeff" if bom else "") + "\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_h5(
    path: Path,
    experiments: dict[str, tuple[dict[str, np.ndarray], dict]],
    *,
    dtype: str = "float32",
    bytes_attrs: bool = False,
) -> Path:
    """An archive as main.py writes it: per experiment a group with 'data' and the attributes."""
    import h5py

    with h5py.File(path, "a") as f:
        for name, (cols, attrs) in experiments.items():
            g = f.create_group(name)
            data = np.column_stack([cols[c] for c in cols]).astype(dtype)
            g.create_dataset("data", data=data, maxshape=(None, data.shape[1]), compression="gzip")
            names = list(cols)
            g.attrs["columns"] = np.array([n.encode() for n in names]) if bytes_attrs else names
            for k, v in attrs.items():
                g.attrs[k] = v.encode() if bytes_attrs and isinstance(v, str) else v
    return path


def logger_attrs(wave: str, ids: list[int], mocap: bool = True, *, old: bool = False) -> dict:
    """The group attributes main.py writes (``old``: the _init_hdf5 names experiment_type, target_pressures_psi)."""
    if old:
        return {
            "timestamp": "2025-11-12T15:17:03.123456",
            "experiment_type": wave,
            "duration_seconds": 120.0,
            "mocap_enabled": mocap,
            "arduino_ids": ids,
            "target_pressures_psi": [3.0] * len(ids),
            "description": "Experiment in progress...",
        }
    return {
        "timestamp": "2025-11-12T15:17:03.123456",
        "wave_function": wave,
        "arduino_ids": ids,
        "target_pressures": [3.0] * len(ids),
        "mocap_enabled": mocap,
    }


def run_cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    """``host import ARGV...`` in this process: its exit code, stdout and stderr."""
    rc = main(["import", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc: int, err: str) -> str:
    """``err`` after checking it is the one-line usage error (exit 2) of ``host import``."""
    assert rc == 2, err
    assert err.startswith("host import: error: ") and err.count("\n") == 1, err
    return err
