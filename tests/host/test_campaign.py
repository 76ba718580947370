"""``host campaign``: the plan, resuming a folder, the manifest, the prompts of a real rig, and
two trials recorded in parallel on the virtual rig.

The resume logic is driven with a recorder that writes synthetic trials (no rig), so every case
is exact: complete trials with the planned settings are skipped, a half-written one is moved to
incomplete/ (its bytes kept) and recorded again, a complete trial with other settings stops the
campaign before anything moves. The paper's plan is its Sec. 2.2: 2 x 3 x 3 x 2 = 36 trials of 200 s.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from pneumarc.cli import main
from pneumarc.errors import PneumaError
from pneumarc.study.campaign import MANIFEST, PlannedTrial, Rig, plan, run_campaign, trial_status
from pneumarc.train.synthetic import synthetic_trial, write_trial
from pneumarc.trial import TrialWriter, read_trial


def test_the_paper_s_plan() -> None:
    trials = plan("paper")
    assert len(trials) == 36 and len({t.name for t in trials}) == 36
    combos = {(t.topology, t.waveform, t.p0_psi, t.pmax_psi) for t in trials}
    assert combos == {
        (a, b, c, d)
        for a in ("coupled", "sealed")
        for b in ("axial", "circular", "triangular")
        for c in (1.0, 2.0, 3.0)
        for d in (5.0, 10.0)
    }
    assert {t.duration_s for t in trials} == {200.0} and {t.period_s for t in trials} == {10.0}
    assert [t.seed for t in trials] == list(range(36))
    assert trials[0].name == "coupled_p1_axial_pmax5"
    # a real rig is rebuilt once per topology and recharged once per P0: settings come in runs
    settings = [(t.topology, t.p0_psi) for t in trials]
    assert sum(1 for a, b in zip(settings, settings[1:], strict=False) if a != b) == 5
    demo = plan("demo")
    assert len(demo) == 12 and {t.duration_s for t in demo} == {60.0}
    narrow = plan("paper", duration_s=30, topologies=["sealed"], p0s_psi=[2], pmaxes_psi=[10])
    assert [t.name for t in narrow] == [
        "sealed_p2_axial_pmax10",
        "sealed_p2_circular_pmax10",
        "sealed_p2_triangular_pmax10",
    ]
    with pytest.raises(PneumaError, match="unknown topology"):
        plan("paper", topologies=["manifold"])
    with pytest.raises(PneumaError, match="--preset"):
        plan("big")
    with pytest.raises(PneumaError, match="record at least 21 s"):
        plan("demo", duration_s=20)


class FakeRecorder:
    """Writes a short synthetic trial declaring the planned settings; ``half`` names come out incomplete."""

    def __init__(self, half: set[str] | None = None) -> None:
        self.calls: list[str] = []
        self.half = half or set()

    def __call__(self, t: PlannedTrial, folder: str) -> dict:
        self.calls.append(t.name)
        trial = synthetic_trial(Path(folder) / t.name, 25.0, t.seed)
        trial.meta["trial"] = t.settings()
        if t.name in self.half:
            w = TrialWriter(Path(folder) / t.name, {"trial": t.settings()})
            w.write_tick({"t_s": 0.0})
            w.close(False, "link lost")
            return {"complete": False, "stop_reason": "link lost", "rows": 1}
        write_trial(Path(folder) / t.name, trial)
        return {"complete": True, "stop_reason": "done", "rows": len(trial)}


def small_plan() -> list[PlannedTrial]:
    return plan("demo", duration_s=25, waveforms=["axial", "circular"], p0s_psi=[1])


def test_resume_skips_complete_trials_and_re_records_half_written_ones(tmp_path: Path) -> None:
    trials = small_plan()
    rec = FakeRecorder(half={trials[1].name})
    lines: list[str] = []
    r = run_campaign(tmp_path, trials, recorder=rec, preset="demo", log=lines.append)
    assert rec.calls == [t.name for t in trials] and r.failed == [trials[1].name] and not r.ok
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["format"] == "pneumarc-campaign" and manifest["preset"] == "demo"
    assert [p["name"] for p in manifest["plan"]] == [t.name for t in trials]
    assert manifest["trials"][trials[1].name]["status"] == "incomplete"
    assert manifest["trials"][trials[0].name]["status"] == "complete"
    half_bytes = (tmp_path / f"{trials[1].name}.csv").read_bytes()
    assert trial_status(tmp_path, trials[1])[0] == "incomplete"

    rec2 = FakeRecorder()
    lines.clear()
    r2 = run_campaign(tmp_path, trials, recorder=rec2, preset="demo", log=lines.append)
    assert rec2.calls == [trials[1].name], "only the half-written trial is recorded again"
    assert r2.ok and r2.skipped == [t.name for t in trials if t.name != trials[1].name]
    kept = tmp_path / "incomplete" / f"{trials[1].name}.1.csv"
    assert kept.read_bytes() == half_bytes, "the half-written trial is kept, not overwritten"
    assert any("half-written (link lost)" in line for line in lines)
    assert read_trial(tmp_path / trials[1].name).meta["complete"]
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["trials"][trials[1].name]["status"] == "complete"
    assert manifest["trials"][trials[1].name]["moved_aside"] == [
        str(kept),
        str(kept.with_suffix(""))[:-2] + ".1.json",
        str(kept.with_suffix(""))[:-2] + ".1.mocap.csv",
    ]

    rec3 = FakeRecorder()
    r3 = run_campaign(tmp_path, trials, recorder=rec3, log=lambda _: None)
    assert rec3.calls == [] and len(r3.skipped) == len(trials)


def test_a_complete_trial_with_other_settings_stops_everything(tmp_path: Path) -> None:
    trials = small_plan()
    run_campaign(tmp_path, trials, recorder=FakeRecorder(), log=lambda _: None)
    meta_path = tmp_path / f"{trials[2].name}.json"
    meta = json.loads(meta_path.read_text())
    meta["trial"]["pmax_psi"] = 5.0
    meta_path.write_text(json.dumps(meta))
    (tmp_path / f"{trials[0].name}.json").write_text(
        (tmp_path / f"{trials[0].name}.json").read_text().replace('"complete": true', '"complete": false')
    )
    before = sorted(p.name for p in tmp_path.rglob("*"))
    rec = FakeRecorder()
    with pytest.raises(PneumaError, match=r"exists with other settings \(pmax_psi 5.0, planned 10.0\)"):
        run_campaign(tmp_path, trials, recorder=rec, log=lambda _: None)
    assert rec.calls == [] and sorted(p.name for p in tmp_path.rglob("*")) == before


def test_a_real_rig_asks_for_each_hardware_change(tmp_path: Path) -> None:
    trials = plan("paper", duration_s=25, waveforms=["axial"], pmaxes_psi=[10])  # 2 topologies x 3 P0
    asked: list[str] = []
    run_campaign(
        tmp_path, trials, Rig(port="/dev/ttyACM0"), recorder=FakeRecorder(), prompt=asked.append, log=lambda _: None
    )
    assert len(asked) == 6
    assert asked[0].startswith("Set the sensing column to coupled, charged to P0 = 1 psi")
    assert "sealed, charged to P0 = 3 psi" in asked[-1]
    asked.clear()
    run_campaign(
        tmp_path, trials, Rig(port="/dev/ttyACM0"), recorder=FakeRecorder(), prompt=asked.append, log=lambda _: None
    )
    assert asked == [], "nothing left to record: nothing to set up"


def test_ctrl_c_on_a_real_rig_stops_the_campaign(tmp_path: Path) -> None:
    trials = plan("paper", duration_s=25, topologies=["sealed"], p0s_psi=[1], pmaxes_psi=[10])

    class Interrupted(FakeRecorder):
        def __call__(self, t: PlannedTrial, folder: str) -> dict:
            entry = super().__call__(t, folder)
            if len(self.calls) == 2:
                entry.update(complete=False, stop_reason="interrupted (Ctrl-C)")
            return entry

    rec = Interrupted()
    with pytest.raises(KeyboardInterrupt):
        run_campaign(
            tmp_path, trials, Rig(port="/dev/ttyACM0"), recorder=rec, prompt=lambda _: None, log=lambda _: None
        )
    assert rec.calls == [trials[0].name, trials[1].name], "record_trial stopped on Ctrl-C: no next trial"
    status = {n: e["status"] for n, e in json.loads((tmp_path / MANIFEST).read_text())["trials"].items()}
    assert status == {trials[0].name: "complete", trials[1].name: "incomplete", trials[2].name: "interrupted"}

    def ctrl_c(_: str) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(tmp_path / "b", trials, Rig(port="/dev/ttyACM0"), recorder=rec, prompt=ctrl_c, log=lambda _: None)
    assert not any((tmp_path / "b").glob("*.csv"))


def test_campaign_cli_lists_and_refuses_mixed_options(tmp_path: Path) -> None:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert main(["campaign", str(tmp_path / "c"), "--preset", "demo", "--list"]) == 0
        assert main(["campaign", str(tmp_path / "c"), "--port", "/dev/ttyACM0", "--jobs", "2"]) == 2
    assert out.getvalue().count("\n") == 12 and out.getvalue().startswith("todo")
    assert "virtual-rig options" in err.getvalue() and not (tmp_path / "c").exists()


def test_two_trials_in_parallel_on_the_virtual_rig(native: list[str], tmp_path: Path) -> None:
    trials = plan("demo", duration_s=25, waveforms=["circular"], p0s_psi=[1])  # coupled and sealed
    lines: list[str] = []
    r = run_campaign(tmp_path, trials, Rig(jobs=2, speed=2.0), preset="demo", log=lines.append)
    print("\n" + "\n".join(lines))
    assert r.ok and sorted(r.recorded) == sorted(t.name for t in trials)
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    for t in trials:
        trial = read_trial(tmp_path / t.name)
        assert trial.meta["complete"] and trial.meta["trial"]["topology"] == t.topology
        assert trial.meta["trial"]["p0_psi"] == 1.0 and len(trial) >= 2500
        entry = manifest["trials"][t.name]
        assert entry["status"] == "complete" and f"--topology {t.topology}" in entry["rig"]["command"]
        assert entry["ticks_without_mocap"] < 25, "mocap is aligned on nearly every tick"
    assert run_campaign(tmp_path, trials, Rig(jobs=2), log=lambda _: None).skipped == [t.name for t in trials]


def test_a_virtual_trial_the_watchdog_ended_because_the_recorder_stalled_is_recorded_again(
    native: list[str], tmp_path: Path, monkeypatch
) -> None:
    import time

    from pneumarc.device import Device
    from pneumarc.study.campaign import INCOMPLETE_DIR, record_virtual

    keep_alive = Device.keep_alive
    calls = {"n": 0}

    def stalled_once(self, *args, **kwargs):  # the first attempt's keep-alive thread is not run for 2 s
        calls["n"] += 1
        if calls["n"] == 40:
            time.sleep(2.0)
        return keep_alive(self, *args, **kwargs)

    monkeypatch.setattr(Device, "keep_alive", stalled_once)
    t = PlannedTrial("sealed_p1_circular_pmax10", "sealed", 1.0, "circular", 10.0, 4.0, seed=3)
    entry = record_virtual(t, str(tmp_path), speed=2.0)
    assert entry["complete"] is True, entry
    [retry] = entry["retries"]
    assert retry["attempt"] == 1 and retry["stop_reason"].startswith("the firmware's watchdog stopped the rig")
    # at least a missed ping (every 0.25 s): the stall was still under way when the watchdog ended the trial
    assert retry["keep_alive"]["thread_longest_gap_s"] >= 0.25 and "the machine stalled the recorder" in retry["why"]
    assert [Path(p).parent.name for p in retry["moved_aside"]] == [INCOMPLETE_DIR] * 3
    kept = json.loads(Path(next(p for p in retry["moved_aside"] if p.endswith(".json"))).read_text())
    assert kept["complete"] is False
    assert read_trial(tmp_path / t.name).meta["complete"] is True
