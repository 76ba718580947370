"""``host train`` and ``host export``: thin wrappers over :mod:`pneumarc.train`.

What they do, with examples, is their ``--help`` (``EPILOG`` below) and the README's command table.
Nothing is written unless everything before it succeeded; an existing file is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from pneumarc.errors import PneumaError
from pneumarc.train import bench as _bench
from pneumarc.train import search as _search
from pneumarc.train.dataset import INPUTS, resolve_trials
from pneumarc.train.header import check_header, generate_header, targets_missed
from pneumarc.train.pipeline import (
    CALIBRATIONS,
    DEFAULT_ALPHA,
    DEFAULT_LAGS,
    TrainedReadout,
    load,
    parse_sensors,
    save,
    train,
    with_calibration,
)
from pneumarc.trial import Trial

EXIT_TARGETS_MISSED = 3  # trained, but the fixed-point model misses its targets: nothing written

EPILOG = """\
examples:
  host train trials/sealed_p1_circular                       # the paper's 5 pouches x 20 lags
  host train trials/a trials/b --sensors 2,3,5 --out models/p235
  host train trials/lab_oct16 --calibration nominal --json  # an imported log (psi) quantised too
  host train trials/a --check firmware/include/readout_weights.h
  host train trials/a --search --search-lags 5,10,20
  host train --bench
  host export models/p235 --header firmware/include/readout_weights.h --overwrite

sensors are pouch numbers P1..P5 (1 = distal, at the end effector); the header stores them as
0-based indices. The pipeline (the paper's): the first and last 10 s of every trial are dropped,
samples without valid mocap are dropped (their pressures still serve as lags), each trial is
split 70/30 in time, features x(t) = [S(t), ..., S(t-L+1)] are standardised, ridge fits a bias.
NMSE is the paper's Eq. 8, over the test samples of all the trials together.
The fixed-point model must stay within 0.05 deg of the float model on every test sample and
raise the test NMSE by at most 0.1 % (both on the counts the firmware reads); when it does not,
nothing is written and the exit status is 3, unless --accept-missed-targets.
A model over psi (an imported lab log has no counts) is not quantised for the firmware, which
reads counts, unless --calibration says how counts became psi.
"""


def _int_list(text: str, option: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise PneumaError(f"{option} {text!r}: expected integers separated by commas") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="fit the paper's readout on trials, quantise it for the firmware, write the header",
        description="Fit the paper's linear readout (tapped delay, standardisation, ridge) on trial files, "
        "fold it into the firmware's integer readout with a proof that nothing overflows, and write "
        "readout_weights.h (shared/readout_format.md).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("trials", nargs="*", metavar="TRIAL", help="trial files (NAME, NAME.csv or NAME.json)")
    p.add_argument("--sensors", default="1,2,3,4,5", metavar="P,P,..", help="pouch numbers 1..5 (default: all)")
    p.add_argument("--lags", type=int, default=DEFAULT_LAGS, metavar="N", help="n_tau (default %(default)s)")
    p.add_argument("--alpha", type=_float, default=DEFAULT_ALPHA, help="ridge penalty (default %(default)s)")
    p.add_argument(
        "--input",
        choices=INPUTS,
        default="auto",
        help="features: ADC counts or psi (default auto: counts when every trial has them)",
    )
    p.add_argument(
        "--calibration",
        choices=CALIBRATIONS,
        help="for a psi model: how counts became psi, so it can be quantised (nominal: "
        "shared/calibration.md at +/-6.144 V; trial: the trials' metadata)",
    )
    p.add_argument("--out", type=Path, metavar="DIR", help="write DIR/model.json and DIR/readout_weights.h")
    p.add_argument("--header", type=Path, metavar="PATH", help="write the header to PATH")
    p.add_argument(
        "--check",
        type=Path,
        metavar="HEADER",
        help="exit 1 unless HEADER is byte for byte what this training generates",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument(
        "--accept-missed-targets",
        action="store_true",
        help="write the header even when the fixed-point model misses its accuracy targets (its banner "
        "says so); without it such a model writes nothing and exits 3",
    )
    p.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="train on a trial that did not end normally (killed mid-write, stopped early) or whose "
        "files do not match its sidecar's counts; refused by default",
    )
    p.add_argument("--json", action="store_true", help="print a machine-readable summary instead")
    s = p.add_argument_group("search: which sensors and lags are worth their cost")
    s.add_argument(
        "--search",
        action="store_true",
        help="train every subset of the five pouches (of at most "
        "--search-max-sensors; --sensors and --lags are not used) x --search-lags, print test NMSE beside "
        "readout cycles and bytes",
    )
    s.add_argument(
        "--search-lags",
        default=",".join(map(str, _search.DEFAULT_LAGS)),
        metavar="N,N,..",
        help="lag counts to try (default %(default)s)",
    )
    s.add_argument("--search-max-sensors", type=int, default=5, metavar="M", help="subsets of at most M pouches")
    b = p.add_argument_group("benchmark")
    b.add_argument(
        "--bench",
        nargs="?",
        type=int,
        const=36,
        metavar="TRIALS",
        help="time the training on TRIALS synthetic trials of 200 s (default 36, the paper's study)",
    )
    p.set_defaults(func=cmd_train)

    e = subparsers.add_parser(
        "export",
        help="write readout_weights.h from a model saved by `host train --out`",
        description="Regenerate readout_weights.h from a saved model (DIR or DIR/model.json): the same bytes "
        "`host train` wrote for it.",
    )
    e.add_argument("model", type=Path, metavar="MODEL", help="DIR or DIR/model.json")
    e.add_argument("--header", type=Path, metavar="PATH", help="write the header to PATH (default: print it)")
    e.add_argument("--check", type=Path, metavar="HEADER", help="exit 1 unless HEADER is what the model generates")
    e.add_argument(
        "--calibration",
        choices=("nominal",),
        help="quantise a psi model through the nominal calibration (its fixed-point scores are then not known)",
    )
    e.add_argument("--overwrite", action="store_true", help="replace an existing header")
    e.add_argument(
        "--accept-missed-targets",
        action="store_true",
        help="write a model that misses its accuracy targets (host train --accept-missed-targets saved)",
    )
    e.set_defaults(func=cmd_export)


def _refuse_existing(paths: list[Path], overwrite: bool) -> None:
    """PneumaError if an output exists (without --overwrite) or its folder does not (except --out's)."""
    for path in paths:
        if path.exists() and not overwrite:
            raise PneumaError(f"{path} exists: choose another output, or pass --overwrite to replace it")


def _need_folder(path: Path) -> None:
    if not path.parent.is_dir():
        raise PneumaError(f"cannot write {path}: folder {path.parent} does not exist")


def _write_all(files: dict[Path, str | TrainedReadout]) -> list[Path]:
    """Writes every file to a temporary name first, then renames them all into place."""
    staged: list[tuple[Path, Path]] = []
    try:
        for path, content in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            if isinstance(content, TrainedReadout):
                save(content, tmp)
            else:
                tmp.write_text(content, encoding="utf-8")
            staged.append((tmp, path))
    except OSError as e:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise PneumaError(f"cannot write {e.filename}: {e.strerror}") from None
    for tmp, path in staged:
        os.replace(tmp, path)
    return [path for _, path in staged]


def _report(r: TrainedReadout) -> list[str]:
    m, fm, q = r.metrics, r.float_model, r.quantised
    pouches = ",".join(f"P{s + 1}" for s in fm.sensors)
    rows = sum(t["kept_rows"] for t in m["per_trial"])
    lines = [
        f"trained {pouches} x {fm.lags} lags, alpha {fm.alpha!r}, on {fm.input} of {len(r.trials)} "
        f"trial(s) ({rows:,} rows after the margins; {m['samples_train']:,} train and {m['samples_test']:,} "
        "test samples)"
    ]
    dropped = sum(t["no_target"] for t in m["per_trial"])
    broken = sum(t["window_broken"] for t in m["per_trial"])
    if dropped or broken:
        lines.append(
            f"  dropped: {dropped:,} rows without valid mocap, {broken:,} samples whose lags cross a lost frame"
        )
    lines.append(
        f"  NMSE (Eq. 8): train {m['nmse_train']:.6g}, test {m['nmse_test_float']:.6g} (float)"
        + (f", test {m['nmse_test_fixed']:.6g} (fixed point)" if m["nmse_test_fixed"] is not None else "")
    )
    if len(m["per_trial"]) > 1:
        for t in m["per_trial"]:
            fixed = f", fixed {t['nmse_test_fixed']:.6g}" if t.get("nmse_test_fixed") is not None else ""
            lines.append(
                f"    {t['name']}: test {t['nmse_test_float']:.6g}{fixed}"
                if t["nmse_test_float"] is not None
                else f"    {t['name']}: test θ constant, no NMSE"
            )
    if q is None:
        lines.append(f"  no fixed-point model: {r.fixed_unavailable}")
        return lines
    tg = m["targets"]
    if m["max_abs_delta_deg"] is not None:
        verdict = "targets met" if tg["met"] else "TARGETS MISSED"
        lines.append(
            f"  fixed vs float on the test set: max |dtheta| {m['max_abs_delta_deg']:.4f} deg (target "
            f"{tg['max_abs_delta_deg']}), NMSE {100 * m['nmse_rel_increase']:+.4f} % (target "
            f"+{100 * tg['rel_nmse_increase']:g} %): {verdict}; {m['saturated_test_samples']} saturated"
        )
        if m.get("input_rounding_max_deg") is not None:
            lines.append(
                f"    (on the counts the firmware reads; the trials' psi are not exactly those counts' psi, "
                f"which moves the float model by up to {m['input_rounding_max_deg']:.4f} deg)"
            )
    lines.append(
        f"  quantised: {q.scheme} rounding, shift {q.model.shift} (the weights fit up to "
        f"{q.shift_limit_weights}), largest |W| {q.max_abs_weight}, {q.weights_saturated} weights clamped, "
        f"{q.centres_clamped} centres clamped, "
        f"weights hash 0x{q.model.hash:08X}"
    )
    lines += ["  " + line for line in q.proof.lines()]
    if r.input_range is not None:  # shared/readout_format.md §8
        lines.append(f"  training range, flagged on the chip beyond it (counts): {r.input_range.describe()}")
    return lines


def _check(path: Path, text: str) -> int:
    problem = check_header(path, text)
    if problem:
        print(problem, file=sys.stderr)
        return 1
    print(f"{path} is up to date")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    if args.bench is not None:
        if args.bench < 1:
            raise PneumaError(f"--bench {args.bench}: expected a number of trials >= 1")
        _bench.bench(args.bench)
        return 0
    if not args.trials:
        raise PneumaError("give the trials to train on: host train TRIAL... (or --bench)")
    args.trials = _read_trials(args)
    if args.search:
        return _cmd_search(args)
    sensors = parse_sensors(args.sensors)
    outputs: dict[str, Path] = {}
    if args.out is not None:
        if args.out.exists() and not args.out.is_dir():
            raise PneumaError(f"--out {args.out}: exists and is not a folder")
        outputs = {"model": args.out / "model.json", "header": args.out / "readout_weights.h"}
    if args.header is not None:
        _need_folder(args.header)
        outputs["explicit_header"] = args.header
    _refuse_existing(list(outputs.values()), args.overwrite)
    readout = train(args.trials, sensors, args.lags, args.alpha, args.input, args.calibration)
    missed = targets_missed(readout)
    if missed and not args.accept_missed_targets:
        return _refuse_missed(readout, missed, args.json)
    text = generate_header(readout, args.accept_missed_targets) if readout.quantised is not None else None
    if text is None and "explicit_header" in outputs:
        raise PneumaError(f"no header written: {readout.fixed_unavailable}")
    files: dict[Path, str | TrainedReadout] = {}
    if "model" in outputs:
        files[outputs["model"]] = readout
        if text is not None:
            files[outputs["header"]] = text
    if "explicit_header" in outputs and text is not None:
        files[outputs["explicit_header"]] = text
    problem = None
    if args.check is not None:
        if text is None:
            raise PneumaError(f"nothing to check {args.check} against: {readout.fixed_unavailable}")
        problem = check_header(args.check, text)  # before writing: an incompatible header stops everything
    status = 1 if problem else 0
    written = _write_all(files) if files else []
    if args.json:
        summary: dict[str, Any] = readout.summary()
        summary["written"] = [str(p) for p in written]
        if args.check is not None:
            summary["check"] = {"header": str(args.check), "up_to_date": status == 0}
        print(json.dumps(summary, indent=1))
    else:
        for line in _report(readout):
            print(line)
        for path in written:
            print(f"wrote {path}")
        if not written:
            print("(nothing written: --out DIR saves the model and its header)")
    if problem:
        print(problem, file=sys.stderr)
    elif args.check is not None and not args.json:
        print(f"{args.check} is up to date")
    return status


def _refuse_missed(readout: TrainedReadout, missed: str, as_json: bool) -> int:
    """Exit status 3, nothing written: the report (or JSON summary), then why on stderr."""
    if as_json:
        print(json.dumps({**readout.summary(), "written": [], "refused": missed}, indent=1))
    else:
        for line in _report(readout):
            print(line)
    print(f"host train: nothing written: {missed}; --accept-missed-targets writes it anyway", file=sys.stderr)
    return EXIT_TARGETS_MISSED


def _read_trials(args: argparse.Namespace) -> list[Trial]:
    """The trials, refused when incomplete (unless --allow-incomplete); warnings go to stderr."""
    return resolve_trials(
        args.trials, allow_incomplete=args.allow_incomplete, warn=lambda line: print(line, file=sys.stderr)
    )


def _cmd_search(args: argparse.Namespace) -> int:
    lags = _int_list(args.search_lags, "--search-lags")
    if not 1 <= args.search_max_sensors <= 5:
        raise PneumaError(f"--search-max-sensors {args.search_max_sensors}: expected 1..5")
    if args.out or args.header or args.check:
        raise PneumaError("--search trains many models and saves none: drop --out, --header and --check")
    found = _search.search(
        args.trials, lags, _search.subsets(args.search_max_sensors), args.alpha, args.input, args.calibration
    )
    if args.json:
        print(
            json.dumps(
                {
                    "cycle_model": dict(zip(("a", "b_per_term", "c_per_sensor"), _search.CYCLE_MODEL, strict=True)),
                    "candidates": [c.to_dict() for c in found],
                },
                indent=1,
            )
        )
        return 0
    a, b, c = _search.CYCLE_MODEL
    print(
        f"{'pouches':<10} {'lags':>4} {'NMSE test':>10} {'fixed':>10} {'cycles':>7} {'% tick':>7} {'flash B':>8} "
        f"{'RAM B':>6}  (* = no cheaper configuration is as good)"
    )
    for cand in found:
        fixed = f"{cand.nmse_test_fixed:10.5f}" if cand.nmse_test_fixed is not None else f"{'-':>10}"
        print(
            f"{cand.pouches:<10} {cand.lags:>4} {cand.nmse_test_float:10.5f} {fixed} {cand.cycles:7d} "
            f"{100 * cand.cycles / _search.TICK_CYCLES:6.2f}% {cand.flash_bytes:8d} {cand.ram_bytes:6d}"
            + ("  *" if cand.pareto else "")
        )
    print(
        f"cycles: atmega2560 push + estimate per tick, {a:.1f} + {b:.2f}·m·L + {c:.1f}·m, fitted to the simavr "
        "benchmark (tools/simavr/bench.sh: 5x20, 3x20, 1x20, 5x10); flash: 2·m·L weights + 3·m + "
        f"{_search.MODEL_BYTES}; RAM: 20·L history + 3·m"
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    readout = load(args.model)
    if args.calibration:
        readout = with_calibration(readout, args.calibration)
    if readout.quantised is None:
        raise PneumaError(f"{args.model}: no header: {readout.fixed_unavailable}")
    missed = targets_missed(readout)
    if missed and not args.accept_missed_targets:
        print(f"host export: nothing written: {missed}; --accept-missed-targets writes it anyway", file=sys.stderr)
        return EXIT_TARGETS_MISSED
    text = generate_header(readout, args.accept_missed_targets)
    if args.check is not None:
        return _check(args.check, text)
    if args.header is None:
        sys.stdout.write(text)
        return 0
    _need_folder(args.header)
    _refuse_existing([args.header], args.overwrite)
    _write_all({args.header: text})
    print(f"wrote {args.header} (weights hash 0x{readout.quantised.model.hash:08X})")
    return 0
