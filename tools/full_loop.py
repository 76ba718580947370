#!/usr/bin/env python3
"""The full loop on the virtual rig, through the real commands: record, train, flash, record again.

    python3 tools/full_loop.py [--backend native|avr] [--topology sealed|coupled] [--p0 PSI]
                               [--seed N] [--speed X] [--train-seconds S] [--test-seconds S]
                               [--work DIR] [--json]

1. ``host sim --speed X`` in the background (the real firmware on a simulated board, the lab's
   twin as the arm); its two lines are the serial port and the mocap stream.
2. ``host record``: the paper's circular waveform (p_max 10 psi, T = 10 s) for
   ``--train-seconds``, with the mocap angle θ beside every tick.
3. ``host train`` on that trial: the paper's readout (P1..P5 x 20 lags), quantised, as a header.
4. ``host flash --port SOCKET --model DIR``: the rig's board rebuilt with those weights; the board
   restarts from the new image and must report the header's weights hash.
5. ``host record`` again for ``--test-seconds``, on the same rig: the twin has moved on, so this
   trial is new data, and the chip now estimates θ with the trained weights.

On the second trial, over the samples the training pipeline would use (the first and last 10 s
dropped, ticks with valid mocap), it prints the NMSE (the paper's Eq. 8) against the mocap θ of
the host's float model (model.json), of its fixed-point twin (the host's bit-exact emulation) and
of the θ̂ the chip streamed. Exit status 0 when the trial runs the new weights and the on-chip
NMSE is within 1 % of the float model's, 1 otherwise, 2 for bad arguments or a failed command.
Trials and the model are kept in ``--work`` (default: a new folder under build/full_loop/).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "host"))

import numpy as np  # noqa: E402

from pneumarc import paths  # noqa: E402
from pneumarc.errors import PneumaError  # noqa: E402
from pneumarc.sim.spawn import HostSim, host_sim, package_env, sim_command  # noqa: E402
from pneumarc.train import emulate_windows, load, nmse  # noqa: E402
from pneumarc.train.dataset import MARGIN_S, trial_samples  # noqa: E402
from pneumarc.trial import read_trial  # noqa: E402

HOST = [sys.executable, "-m", "pneumarc.cli"]
REL_TOLERANCE = 0.01  # the on-chip NMSE within 1 % of the float model's


class Failed(Exception):
    """A command of the loop failed: its message is the reason."""


def _say(line: str, quiet: bool) -> None:
    if not quiet:
        print(line, flush=True)


def host(args: list[str], quiet: bool) -> str:
    """Runs ``host ARGS`` and returns its stdout; Failed with its stderr's last line if it fails."""
    _say("$ host " + shlex.join(args), quiet)
    done = subprocess.run([*HOST, *args], capture_output=True, text=True, cwd=REPO, env=package_env())
    for line in done.stdout.splitlines():
        _say("  " + line, quiet)
    if done.returncode != 0:
        err = [ln for ln in done.stderr.splitlines() if ln.strip()]
        raise Failed(err[-1] if err else f"host {args[0]} exited with status {done.returncode}")
    return done.stdout


def start_sim(args: argparse.Namespace, quiet: bool, stack: ExitStack) -> HostSim:
    """``host sim`` in the background (stopped when ``stack`` closes); Failed if it does not start."""
    options = {
        "backend": args.backend,
        "topology": args.topology,
        "p0_psi": args.p0,
        "seed": args.seed,
        "speed": args.speed,
    }
    _say("$ host " + shlex.join(sim_command(**options)[3:]) + " &", quiet)
    try:
        sim = stack.enter_context(host_sim(**options, cwd=REPO, stop_timeout_s=15.0))
    except PneumaError as e:
        raise Failed(str(e)) from None
    _say(f"  {sim.serial_url}\n  {sim.mocap_url}", quiet)
    return sim


def record(port: str, mocap: str, out: Path, seconds: float, args: argparse.Namespace, quiet: bool) -> None:
    host(
        [
            "record",
            "--port",
            port,
            "--mocap",
            mocap,
            "--bodies",
            "1,3",
            "--waveform",
            "circular",
            "--pmax",
            "10",
            "--duration",
            f"{seconds:g}",
            "--topology",
            args.topology,
            "--p0",
            f"{args.p0:g}",
            "--out",
            str(out),
            "--no-progress",
        ],
        quiet,
    )


def score(trial_path: Path, model_dir: Path) -> dict:
    """NMSE against mocap θ on a trial of the float model, its fixed-point twin and the chip's θ̂,
    over the samples the training pipeline would take from it (all of them: none trained on it)."""
    readout = load(model_dir)
    fm, fixed = readout.float_model, readout.fixed
    trial = read_trial(trial_path)
    samples = trial_samples(trial, fm.sensors, fm.lags, "counts")
    theta = samples.targets("all")
    float_hat = fm.predict(samples.features("all"))
    fixed_hat = emulate_windows(fixed, samples.windows("all").astype(np.int64)).theta_mdeg / 1000.0
    # the chip's θ̂ of each sample's newest tick: samples.idx indexes the rows kept after the margins
    t_s = np.asarray(trial.ticks["t_s"], dtype=float)
    t_rel = t_s - t_s[0]
    kept = np.flatnonzero((t_rel >= MARGIN_S) & (t_rel <= t_rel[-1] - MARGIN_S))
    chip_hat = np.asarray(trial.ticks["theta_hat_deg"], dtype=float)[kept[samples.idx]]
    hashes = trial.meta.get("firmware", {}).get("weights_hash")
    out = {
        "trial": str(trial_path),
        "samples": int(len(theta)),
        "weights_hash_in_trial": hashes,
        "weights_hash_of_model": f"0x{fixed.hash:08X}",
        "nmse_float": nmse(theta, float_hat),
        "nmse_fixed": nmse(theta, fixed_hat),
        "nmse_on_chip": nmse(theta, chip_hat),
        "max_abs_chip_minus_fixed_deg": float(np.max(np.abs(chip_hat - fixed_hat))),
        "max_abs_chip_minus_float_deg": float(np.max(np.abs(chip_hat - float_hat))),
    }
    out["on_chip_vs_float"] = (out["nmse_on_chip"] - out["nmse_float"]) / out["nmse_float"]
    out["ok"] = bool(hashes == out["weights_hash_of_model"] and abs(out["on_chip_vs_float"]) <= REL_TOLERANCE)
    return out


def run(args: argparse.Namespace) -> dict:
    quiet = args.json
    work = args.work or paths.build_dir() / "full_loop" / time.strftime("%Y%m%d-%H%M%S")
    work.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    with ExitStack() as stack:
        sim = start_sim(args, quiet, stack)
        port, mocap = sim.serial_url, sim.mocap_url
        _say(f"\n==> 1. a {args.train_seconds:g} s trial to train on", quiet)
        record(port, mocap, work / "train", args.train_seconds, args, quiet)
        _say("\n==> 2. the paper's readout, trained and quantised", quiet)
        host(["train", str(work / "train"), "--out", str(work / "model"), "--overwrite"], quiet)
        _say("\n==> 3. flashed into the virtual rig's board", quiet)
        host(["flash", "--port", port, "--model", str(work / "model")], quiet)
        _say(f"\n==> 4. a {args.test_seconds:g} s trial with the new weights on the chip", quiet)
        record(port, mocap, work / "test", args.test_seconds, args, quiet)
    result = score(work / "test", work / "model")
    result["seconds"] = time.monotonic() - started
    result["work"] = str(work)
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--backend", choices=("native", "avr"), default="native")
    p.add_argument("--topology", choices=("sealed", "coupled"), default="sealed")
    p.add_argument("--p0", type=float, default=2.0, metavar="PSI")
    p.add_argument("--seed", type=int, default=7, help="the twin's seed (default 7)")
    p.add_argument("--speed", type=float, default=3.0, metavar="X", help="multiple of real time (default 3)")
    p.add_argument("--train-seconds", type=float, default=120.0, metavar="S", help="the first trial (default 120)")
    p.add_argument("--test-seconds", type=float, default=60.0, metavar="S", help="the second trial (default 60)")
    p.add_argument("--work", type=Path, metavar="DIR", help="where the trials and the model go")
    p.add_argument("--json", action="store_true", help="print only the result, as JSON")
    args = p.parse_args(argv)
    if min(args.train_seconds, args.test_seconds) <= 25:
        p.error("trials must be longer than 25 s: the pipeline drops 10 s at each end")
    try:
        r = run(args)
    except Failed as e:
        print(f"full loop: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r, indent=1))
        return 0 if r["ok"] else 1
    print(f"\n==> the second trial, {r['samples']} samples after the 10 s margins: NMSE (Eq. 8) against mocap θ")
    print(f"  float model (host)              {r['nmse_float']:.5f}")
    print(f"  fixed point (host's emulation)  {r['nmse_fixed']:.5f}")
    print(
        f"  on-chip θ̂ (streamed)            {r['nmse_on_chip']:.5f}   ({100 * r['on_chip_vs_float']:+.4f} % of the "
        f"float model's; max |on-chip - float| {r['max_abs_chip_minus_float_deg']:.4f} deg)"
    )
    same = (
        "the model's"
        if r["weights_hash_in_trial"] == r["weights_hash_of_model"]
        else f"NOT the model's {r['weights_hash_of_model']}"
    )
    print(f"  weights hash in the trial's metadata: {r['weights_hash_in_trial']}, {same}")
    print(
        f"  {'OK' if r['ok'] else 'FAILED'}: on-chip within {100 * REL_TOLERANCE:g} % of the float model "
        f"({r['seconds']:.0f} s; files in {os.path.relpath(r['work'], REPO)})"
    )
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
