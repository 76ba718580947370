"""``host campaign``: the paper's matched trials, recorded into one folder, resumably.

:func:`plan` lists a preset's trials (``paper``: Sec. 2.2's 36 trials of 200 s; ``demo``: 12 of
60 s); :func:`run_campaign` records the ones the folder lacks, on the virtual rig or a real one.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as _dt
import json
import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pneumarc import __version__
from pneumarc.errors import PneumaError
from pneumarc.record.session import PERIOD_S, TOPOLOGIES, WATCHDOG_STOPPED, WAVEFORMS, RecordResult, TrialSpec
from pneumarc.sim.spawn import host_sim
from pneumarc.trial import FORMAT_NAME, TrialPaths, write_json_atomic

MANIFEST = "campaign.json"
MANIFEST_FORMAT = "pneumarc-campaign"
INCOMPLETE_DIR = "incomplete"
LOG_DIR = "logs"
DEFAULT_SPEED = {"native": 2.0, "avr": 1.0}
MIN_DURATION_S = 21.0  # the study's 2 x 10 s margins, K = 40 delays and a few samples, whole seconds
VIRTUAL_ATTEMPTS = 3  # a virtual-rig trial the watchdog ended (the machine stalled the recorder) is tried again


@dataclass(frozen=True)
class Preset:
    topologies: tuple[str, ...]
    waveforms: tuple[str, ...]
    p0s_psi: tuple[float, ...]
    pmaxes_psi: tuple[float, ...]
    duration_s: float
    description: str


PRESETS: dict[str, Preset] = {
    "paper": Preset(
        ("coupled", "sealed"),
        WAVEFORMS,
        (1.0, 2.0, 3.0),
        (5.0, 10.0),
        200.0,
        "the paper's 36 matched trials: 2 topologies x 3 waveforms x P0 1, 2, 3 psi x p_max 5, 10 psi, "
        "200 s each (Sec. 2.2)",
    ),
    "demo": Preset(
        ("coupled", "sealed"),
        WAVEFORMS,
        (1.0, 3.0),
        (10.0,),
        60.0,
        "12 trials: 2 topologies x 3 waveforms x P0 1, 3 psi, p_max 10 psi, 60 s each (a few minutes on "
        "the virtual rig; the p_max comparison needs the paper preset)",
    ),
}


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of a campaign: its name, the settings it declares, the virtual rig's seed."""

    name: str
    topology: str
    p0_psi: float
    waveform: str
    pmax_psi: float
    duration_s: float
    period_s: float = PERIOD_S
    seed: int = 0

    def spec(self) -> TrialSpec:
        return TrialSpec(
            waveform=self.waveform,
            pmax_psi=self.pmax_psi,
            duration_s=self.duration_s,
            topology=self.topology,
            p0_psi=self.p0_psi,
            period_s=self.period_s,
        )

    def settings(self) -> dict[str, Any]:
        return {
            "topology": self.topology,
            "p0_psi": self.p0_psi,
            "waveform": self.waveform,
            "pmax_psi": self.pmax_psi,
            "duration_s": self.duration_s,
            "period_s": self.period_s,
        }

    def mismatch(self, declared: dict[str, Any]) -> str | None:
        """None when a sidecar's ``trial`` block declares this trial's settings, else the first difference."""
        for key, want in self.settings().items():
            got = declared.get(key)
            same = (
                got == want
                if isinstance(want, str)
                else (isinstance(got, (int, float)) and abs(float(got) - want) <= 1e-9 * max(1.0, abs(want)))
            )
            if not same:
                return f"{key} {got!r}, planned {want!r}"
        return None


def trial_name(topology: str, p0_psi: float, waveform: str, pmax_psi: float) -> str:
    return f"{topology}_p{p0_psi:g}_{waveform}_pmax{pmax_psi:g}"


def plan(
    preset: str = "paper",
    *,
    duration_s: float | None = None,
    seed: int = 0,
    topologies: Sequence[str] | None = None,
    waveforms: Sequence[str] | None = None,
    p0s_psi: Sequence[float] | None = None,
    pmaxes_psi: Sequence[float] | None = None,
) -> list[PlannedTrial]:
    """The trials of ``preset``, any axis narrowed or the duration changed; ordered topology, P0,
    waveform, p_max (a real rig is rebuilt once per topology and recharged once per P0). Trial i
    of the list gets the virtual rig's seed ``seed + i``."""
    if preset not in PRESETS:
        raise PneumaError(f"--preset {preset!r}: expected one of {', '.join(PRESETS)}")
    p = PRESETS[preset]
    topologies = tuple(topologies or p.topologies)
    waveforms = tuple(waveforms or p.waveforms)
    bad = [t for t in topologies if t not in TOPOLOGIES] + [w for w in waveforms if w not in WAVEFORMS]
    if bad:
        raise PneumaError(
            f"unknown topology or waveform {bad[0]!r} (topologies: {', '.join(TOPOLOGIES)}; "
            f"waveforms: {', '.join(WAVEFORMS)})"
        )
    duration = float(duration_s if duration_s is not None else p.duration_s)
    if duration < MIN_DURATION_S:
        raise PneumaError(
            f"--duration {duration:g}: host study drops 10 s at each end of a trial and then needs "
            f"0.4 s of history: record at least {MIN_DURATION_S:g} s (the paper: 200 s)"
        )
    out: list[PlannedTrial] = []
    for topology in topologies:
        for p0 in p0s_psi or p.p0s_psi:
            for waveform in waveforms:
                for pmax in pmaxes_psi or p.pmaxes_psi:
                    out.append(
                        PlannedTrial(
                            trial_name(topology, float(p0), waveform, float(pmax)),
                            topology,
                            float(p0),
                            waveform,
                            float(pmax),
                            duration,
                            seed=seed + len(out),
                        )
                    )
    for t in out:
        t.spec().check()
    return out


# --- what is in the folder already ----------------------------------------------------------
def trial_status(folder: Path, t: PlannedTrial) -> tuple[str, str | None]:
    """``todo`` (no files), ``done`` (complete, the planned settings), ``incomplete`` (half-written
    or unreadable: re-record) or ``conflict`` (complete with other settings), and why."""
    paths = TrialPaths.of(folder / t.name)
    if not paths.existing():
        return "todo", None
    if not paths.meta.exists() or not paths.csv.exists():
        return "incomplete", "files missing"
    try:
        meta = json.loads(paths.meta.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:  # ValueError: not UTF-8 (UnicodeDecodeError) or not JSON
        return "incomplete", f"sidecar unreadable ({e})"
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        return "conflict", f"{paths.meta} is not a PneumaRC trial"
    if not meta.get("complete"):
        return "incomplete", meta.get("stop_reason") or "not finished"
    why = t.mismatch(meta.get("trial") or {})
    return ("conflict", why) if why else ("done", None)


def move_aside(folder: Path, name: str) -> list[str]:
    """Moves a half-written trial's files into ``DIR/incomplete/`` under a free name; returns the new paths."""
    target = folder / INCOMPLETE_DIR
    target.mkdir(exist_ok=True)
    n = 1
    while TrialPaths.of(target / f"{name}.{n}").existing():
        n += 1
    moved = []
    src, dst = TrialPaths.of(folder / name), TrialPaths.of(target / f"{name}.{n}")
    for a, b in ((src.csv, dst.csv), (src.meta, dst.meta), (src.mocap, dst.mocap)):
        if a.exists():
            os.replace(a, b)
            moved.append(str(b))
    tmp = src.meta.with_name(src.meta.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    return moved


# --- recording -----------------------------------------------------------------------------
def _summary(result: RecordResult, wall_s: float) -> dict[str, Any]:
    c = result.counts
    return {
        "complete": result.complete,
        "stop_reason": result.stop_reason,
        "wall_s": round(wall_s, 2),
        "rows": c.get("rows"),
        "seq_gaps": c.get("seq_gaps"),
        "ticks_without_mocap": c.get("ticks_without_mocap"),
        "mocap_frames": c.get("mocap_frames"),
        "link_errors": sum((c.get("link_errors") or {}).values()),
        "overruns": c.get("overruns"),
    }


def record_virtual(
    t: PlannedTrial,
    folder: str,
    backend: str = "native",
    speed: float = 2.0,
    python: str = sys.executable,
    attempts: int = VIRTUAL_ATTEMPTS,
) -> dict[str, Any]:
    """One trial on a fresh virtual rig (``host sim`` as a subprocess); the manifest's entry for it.
    Runs in a worker process of :func:`run_campaign`. A trial that the firmware's watchdog ended
    (on the virtual rig, only a recorder the machine did not run for a second stops feeding it)
    is moved to ``incomplete/`` and recorded again, up to ``attempts`` in all; the entry's
    ``retries`` says why, with what the recorder measured of its own stall."""
    out = Path(folder)
    retries: list[dict[str, Any]] = []
    for attempt in range(1, attempts + 1):
        entry = _record_virtual_once(t, out, backend, speed, python, attempt)
        reason = str(entry.get("stop_reason") or "")
        if entry.get("complete") or not reason.startswith(WATCHDOG_STOPPED) or attempt == attempts:
            break
        stall = _keep_alive_of(out / t.name)
        gap = stall.get("thread_longest_gap_s", float("nan"))
        retries.append(
            {
                "attempt": attempt,
                "stop_reason": reason,
                "keep_alive": stall,
                "why": "the firmware's watchdog ended it: the machine stalled the recorder (its keep-alive "
                f"thread did not run for at least {gap:g} s); recorded again",
                "moved_aside": move_aside(out, t.name),
            }
        )
    if retries:
        entry["retries"] = retries
    return entry


def _keep_alive_of(name: Path) -> dict[str, Any]:
    """What a trial's sidecar says of the recorder's keep-alive (record.py), or {}."""
    try:
        meta = json.loads(TrialPaths.of(name).meta.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return dict(meta.get("keep_alive") or {}) if isinstance(meta, dict) else {}


def _record_virtual_once(
    t: PlannedTrial, out: Path, backend: str, speed: float, python: str, attempt: int
) -> dict[str, Any]:
    from pneumarc.mocap.natnet_client import NatNetClient
    from pneumarc.record.session import record_trial

    log_path = out / LOG_DIR / (f"{t.name}.sim.log" if attempt == 1 else f"{t.name}.attempt{attempt}.sim.log")
    log_path.parent.mkdir(exist_ok=True)
    started = time.monotonic()
    with host_sim(
        backend=backend, topology=t.topology, p0_psi=t.p0_psi, seed=t.seed, speed=speed, log=log_path, python=python
    ) as sim:
        cmd = sim.command
        mocap = NatNetClient(sim.mocap_url, [1, 2, 3])
        try:
            result = record_trial(
                sim.serial_url, out / t.name, t.spec(), mocap=mocap, mocap_url=sim.mocap_url, overwrite=attempt > 1
            )
        finally:
            mocap.close()
    entry = _summary(result, time.monotonic() - started)
    text = log_path.read_text(encoding="utf-8", errors="replace")
    entry["pace_warnings"] = text.count("cannot keep")
    entry["rig"] = {"backend": backend, "speed": speed, "seed": t.seed, "command": " ".join(cmd[1:])}
    return entry


def record_real(t: PlannedTrial, folder: str, port: str, mocap_url: str | None) -> dict[str, Any]:
    """One trial on the rig at ``port`` (mocap from ``mocap_url``, or none)."""
    from pneumarc.record.session import record_trial

    mocap = None
    started = time.monotonic()
    try:
        if mocap_url:
            from pneumarc.mocap.natnet_client import NatNetClient

            mocap = NatNetClient(mocap_url, [1, 2, 3])
        result = record_trial(port, Path(folder) / t.name, t.spec(), mocap=mocap, mocap_url=mocap_url)
    finally:
        if mocap is not None:
            mocap.close()
    entry = _summary(result, time.monotonic() - started)
    entry["rig"] = {"port": port, "mocap": mocap_url}
    return entry


# --- the campaign --------------------------------------------------------------------------
@dataclass
class Rig:
    """Where a campaign records: the virtual rig (``port`` None) or a real one."""

    port: str | None = None
    mocap_url: str | None = None
    backend: str = "native"
    speed: float | None = None
    jobs: int | None = None

    @property
    def virtual(self) -> bool:
        return self.port is None

    def describe(self) -> dict[str, Any]:
        if self.virtual:
            return {"kind": "virtual", "backend": self.backend, "speed": self.pace, "jobs": self.workers}
        return {"kind": "real", "port": self.port, "mocap": self.mocap_url}

    @property
    def pace(self) -> float:
        return float(self.speed) if self.speed is not None else DEFAULT_SPEED.get(self.backend, 1.0)

    @property
    def workers(self) -> int:
        if not self.virtual:
            return 1
        return max(1, int(self.jobs) if self.jobs is not None else min(2, os.cpu_count() or 1))


@dataclass
class CampaignResult:
    folder: Path
    manifest: dict[str, Any]
    recorded: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed


def _load_manifest(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise PneumaError(f"{path}: not a readable campaign manifest ({e}); move it away to start afresh") from None
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT:
        raise PneumaError(f"{path}: not a PneumaRC campaign manifest")
    return doc


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def run_campaign(
    folder: str | os.PathLike[str],
    trials: Sequence[PlannedTrial],
    rig: Rig | None = None,
    *,
    preset: str | None = None,
    prompt: Callable[[str], Any] = input,
    log: Callable[[str], None] = print,
    recorder: Callable[[PlannedTrial, str], dict[str, Any]] | None = None,
) -> CampaignResult:
    """Records the planned trials that ``folder`` lacks; returns what happened.

    A **plan** (:func:`plan`) is the list of trials of a preset: ``paper`` is the paper's 2 topologies
    x 3 waveforms x P0 in {1, 2, 3} psi x p_max in {5, 10} psi = 36 trials of 200 s (Sec. 2.2);
    ``demo`` is 12 trials of 60 s (P0 1 and 3, p_max 10), a few minutes on the virtual rig. Each
    trial is named after its settings (``sealed_p1_circular_pmax10``) and recorded by
    :func:`pneumarc.record.session.record_trial` into ``DIR/NAME.csv``, ``.json``, ``.mocap.csv``.

    **Resuming.** Run again on the same folder, a campaign skips every trial whose sidecar says
    ``complete`` and whose declared settings are the planned ones, and records the rest. A
    half-written trial (``complete: false``: interrupted, crashed, link lost) is never used: its
    files are moved to ``DIR/incomplete/`` (kept, not overwritten) and it is recorded again. A
    complete trial with other settings under a planned name stops the campaign before anything is
    recorded (choose another folder). ``DIR/campaign.json``, the manifest, is rewritten after each
    trial: the plan, the rig, and per trial its status, counts and wall time.

    **Rigs.** On the virtual rig (the default) each trial runs ``host sim`` as a subprocess with the
    trial's topology, P0 and seed at a steady ``--speed`` (receive-time alignment of mocap needs a
    steady pace; about 2 for the native board with two trials at once on two cores, 1 for avr),
    and records against the two URLs it prints; ``jobs`` trials run at once, each in its own
    process. On a real rig (``port`` and ``mocap_url`` given) trials run one after another, ordered
    so that the sensing column is rebuilt as rarely as possible, and the campaign asks the operator
    (``prompt``) to set the topology and P0 before the first trial of each setting: the host cannot
    see them, it records what is declared.

    ``recorder`` replaces the recording (tests): called as ``recorder(trial, folder)`` in this
    process, one trial after another, it must write the trial and return its manifest entry
    (``complete`` at least); the prompts for hardware changes still come when ``rig`` is real."""
    rig = rig or Rig()
    if not trials:
        raise PneumaError("the campaign has no trials")
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise PneumaError("two planned trials have the same name")
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise PneumaError(f"{out} is a file: a campaign records into a folder")
    statuses = {t.name: trial_status(out, t) if out.is_dir() else ("todo", None) for t in trials}
    conflicts = [(n, why) for n, (s, why) in statuses.items() if s == "conflict"]
    if conflicts:
        n, why = conflicts[0]
        raise PneumaError(
            f"{out / n} exists with other settings ({why}): record this campaign into another folder "
            "(nothing was recorded or moved)"
        )
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST
    manifest = _load_manifest(manifest_path)
    manifest.update(
        {
            "format": MANIFEST_FORMAT,
            "format_version": 1,
            "preset": preset,
            "rig": rig.describe(),
            "host": {"version": __version__, "python": sys.version.split()[0], "platform": platform.platform()},
            "plan": [{"name": t.name, **t.settings(), "seed": t.seed} for t in trials],
        }
    )
    manifest.setdefault("started_utc", _now())
    entries: dict[str, Any] = manifest.setdefault("trials", {})
    result = CampaignResult(out, manifest)

    def save() -> None:
        manifest["updated_utc"] = _now()
        write_json_atomic(manifest_path, manifest)

    todo = []
    for t in trials:
        status, why = statuses[t.name]
        entry = entries.setdefault(t.name, {})
        entry["settings"] = t.settings()
        if status == "done":
            entry["status"] = "complete"
            result.skipped.append(t.name)
            continue
        moved_before = list(entry.get("moved_aside", []))
        if status == "incomplete":
            moved_before += move_aside(out, t.name)
            log(f"{t.name}: half-written ({why}): moved to {INCOMPLETE_DIR}/ and recorded again")
        entry.clear()  # what an earlier attempt reported no longer holds
        entry.update(settings=t.settings(), status="pending", **({"moved_aside": moved_before} if moved_before else {}))
        todo.append(t)
    save()
    if result.skipped:
        log(f"{len(result.skipped)} of {len(trials)} trials are in {out} already (complete, as planned): skipped")
    if not todo:
        log("nothing to record")
        return result
    where = (
        f"the virtual rig ({rig.backend}, --speed {rig.pace:g}, {rig.workers} at once)"
        if rig.virtual
        else f"the rig at {rig.port}"
    )
    log(f"recording {len(todo)} trial(s) of {todo[0].duration_s:g} s on {where} into {out}")

    def finish(t: PlannedTrial, entry: dict[str, Any] | None, error: str | None, done: int) -> None:
        e = entries[t.name]
        if entry is not None:
            e.update(entry)
        if error is not None:
            e.update({"complete": False, "stop_reason": error})
        ok = bool(e.get("complete"))
        e["status"] = "complete" if ok else "incomplete"
        e["finished_utc"] = _now()
        (result.recorded if ok else result.failed).append(t.name)
        save()
        line = (
            f"[{done}/{len(todo)}] {t.name}: {e.get('rows')} ticks, {e.get('seq_gaps')} lost frames, "
            f"{e.get('ticks_without_mocap')} without mocap, {e.get('wall_s')} s"
        )
        if e.get("pace_warnings"):
            line += f"; the rig fell behind its pace {e['pace_warnings']} time(s) (lower --speed or --jobs)"
        if e.get("retries"):
            line += (
                f"; recorded {len(e['retries']) + 1} times: the machine stalled the recorder and the "
                "firmware's watchdog stopped the rig (see the manifest)"
            )
        log(
            line
            if ok
            else f"[{done}/{len(todo)}] {t.name}: INCOMPLETE ({e.get('stop_reason')}); run the campaign "
            "again to record it again"
        )

    def interrupted() -> None:
        for t in todo:
            if entries[t.name].get("status") == "pending":
                entries[t.name]["status"] = "interrupted"
        save()

    if recorder is not None or not rig.virtual:
        last_setting = None
        try:
            for i, t in enumerate(todo, 1):
                if not rig.virtual and (t.topology, t.p0_psi) != last_setting:
                    count = sum(1 for u in todo[i - 1 :] if (u.topology, u.p0_psi) == (t.topology, t.p0_psi))
                    prompt(
                        f"Set the sensing column to {t.topology}, charged to P0 = {t.p0_psi:g} psi, then press "
                        f"Enter to record {count} trial(s) (Ctrl-C to stop): "
                    )
                last_setting = (t.topology, t.p0_psi)
                try:
                    if recorder is not None:
                        entry = recorder(t, str(out))
                    else:
                        assert rig.port is not None, "a rig that is not virtual has a port"
                        entry = record_real(t, str(out), rig.port, rig.mocap_url)
                    finish(t, entry, None, i)
                except PneumaError as e:
                    finish(t, None, str(e), i)
                if str(entries[t.name].get("stop_reason", "")).startswith("interrupted"):
                    raise KeyboardInterrupt  # record_trial stopped on Ctrl-C: so does the campaign
        except KeyboardInterrupt:
            interrupted()
            raise
        return result

    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=rig.workers, mp_context=ctx) as pool:
        futures = {pool.submit(record_virtual, t, str(out), rig.backend, rig.pace): t for t in todo}
        done = 0
        try:
            for fut in cf.as_completed(futures):
                t = futures[fut]
                done += 1
                try:
                    finish(t, fut.result(), None, done)
                except PneumaError as e:
                    finish(t, None, str(e), done)
                except cf.process.BrokenProcessPool as e:
                    finish(t, None, f"worker died ({e})", done)
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            interrupted()
            raise
    return result


def describe_plan(trials: Sequence[PlannedTrial]) -> str:
    """One line per planned trial (``host campaign --list``)."""
    return "\n".join(
        f"{t.name}: {t.topology}, P0 {t.p0_psi:g} psi, {t.waveform}, p_max {t.pmax_psi:g} psi, "
        f"{t.duration_s:g} s, seed {t.seed}"
        for t in trials
    )
