"""``host campaign`` and ``host study``: thin wrappers over :mod:`pneumarc.study`.

``host campaign DIR`` records a preset's trials, resumably (:func:`pneumarc.study.campaign.run_campaign`);
``host study TRIAL|DIR...`` prints Table 2 beside the paper's (:func:`pneumarc.study.aggregation.run_study`),
``--out`` writes the report and figures, ``--bench`` times the ablation (:mod:`pneumarc.study.bench`).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import textwrap
import time
from pathlib import Path

from pneumarc.cli_types import positive_number
from pneumarc.errors import PneumaError
from pneumarc.record.session import TOPOLOGIES, WAVEFORMS
from pneumarc.study import campaign as _campaign
from pneumarc.study import figures, report
from pneumarc.study.aggregation import run_study
from pneumarc.study.bench import bench

CAMPAIGN_EPILOG = """\
examples:
  host campaign runs/demo --preset demo              # 12 trials of 60 s on the virtual rig
  host campaign runs/paper                           # the paper's 36 trials of 200 s (about 30 min here)
  host campaign runs/paper --jobs 1 --speed 3.5      # one trial at a time: a core left for other work
  host campaign runs/bench --port /dev/ttyACM0 --mocap natnet://239.255.42.99:1511?server=192.168.0.10
                                                     # a real rig: asks you to set topology and P0
  host campaign runs/paper --list                    # the plan, recording nothing

presets:
{presets}
Run again on the same folder to resume: complete trials with the planned settings are skipped,
half-written ones are moved to DIR/incomplete/ and recorded again. DIR/campaign.json is the
manifest. Then: host study DIR --out DIR/report
"""

STUDY_EPILOG = """\
examples:
  host study runs/demo                           # Table 2 beside the paper's
  host study runs/paper --out runs/paper/report  # report.md, study.json, figures
  host study trials/lab_*.json --out lab_report  # imported lab logs
  host study --bench                             # the ablation: one Gram matrix vs scikit-learn per subset

Every trial gets its own readout (5 pouches x 20 lags, ridge alpha 0.01, the first and last 10 s
dropped, a chronological 70/30 split); NMSE is Eq. 8 on its test part. Trials without ground truth
(no valid mocap) are listed and kept for MC and diversity only. Incomplete trials, trials too
short for the margins and lags, and trials of mixed sampling rates or sensor maps are refused.
"""


def _floats(text: str, option: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise PneumaError(f"{option} {text!r}: expected numbers separated by commas") from None


def _names(text: str, option: str, allowed: tuple[str, ...]) -> list[str]:
    items = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in items if v not in allowed]
    if bad:
        raise PneumaError(f"{option} {bad[0]!r}: expected some of {', '.join(allowed)}")
    return items


def register(subparsers: argparse._SubParsersAction) -> None:
    c = subparsers.add_parser(
        "campaign",
        help="record the paper's matched trials (or a demo set) into a folder, resumably",
        description="Record a campaign of matched trials (topology x P0 x waveform x p_max) into DIR, on the "
        "virtual rig or a real one. Resumable: run it again to record what is missing.",
        epilog=CAMPAIGN_EPILOG.format(
            presets="\n".join(
                textwrap.fill(f"{k}: {v.description}", 96, initial_indent="  ", subsequent_indent="    ")
                for k, v in _campaign.PRESETS.items()
            )
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("folder", type=Path, metavar="DIR", help="where the trials and campaign.json go")
    c.add_argument("--preset", choices=tuple(_campaign.PRESETS), default="paper", help="the plan (default paper)")
    c.add_argument("--duration", type=positive_number, metavar="S", help="seconds per trial (default: the preset's)")
    c.add_argument("--topologies", metavar="T,T", help=f"only these of {', '.join(TOPOLOGIES)}")
    c.add_argument("--waveforms", metavar="W,W", help=f"only these of {', '.join(WAVEFORMS)}")
    c.add_argument("--p0", metavar="PSI,PSI", help="only these P0 values")
    c.add_argument("--pmax", metavar="PSI,PSI", help="only these p_max values")
    c.add_argument("--seed", type=int, default=0, help="virtual rig: trial i gets the twin's seed SEED + i (default 0)")
    c.add_argument("--list", action="store_true", help="print the plan and what the folder holds, record nothing")
    v = c.add_argument_group("virtual rig (the default)")
    v.add_argument("--backend", choices=("native", "avr"), default="native", help="the board (default native)")
    v.add_argument(
        "--speed",
        type=positive_number,
        metavar="X",
        help="each rig's steady pace, x real time (default 2 native, 1 avr: what two at once keep here)",
    )
    v.add_argument("--jobs", type=int, metavar="N", help="trials at once (default: 2, or 1 on one CPU)")
    r = c.add_argument_group("real rig")
    r.add_argument("--port", help="the Arduino's serial port: record on the real rig, asking for each hardware change")
    r.add_argument("--mocap", metavar="URL", help="the NatNet stream (with --port)")
    c.set_defaults(func=cmd_campaign)

    s = subparsers.add_parser(
        "study",
        help="the paper's metrics, statistics and ablation over trials, beside the paper's numbers",
        description="Compute the paper's per-trial metrics (NMSE, MC, r̄, CCC, PC1, PR, sensitivity), its "
        "statistics and its sensor ablation over trial files or campaign folders, and show them beside the "
        "paper's published values.",
        epilog=STUDY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("trials", nargs="*", metavar="TRIAL|DIR", help="trial files, or folders of them")
    s.add_argument("--out", type=Path, metavar="DIR", help="write DIR/report.md, DIR/study.json and the figures")
    s.add_argument("--overwrite", action="store_true", help="replace an existing report in --out")
    fig = s.add_mutually_exclusive_group()
    fig.add_argument(
        "--figures",
        action="store_true",
        default=None,
        help="write the figures (needs matplotlib; default: when it is installed)",
    )
    fig.add_argument("--no-figures", dest="figures", action="store_false", help="no figures")
    s.add_argument("--title", help="the report's title (default: from the folder)")
    s.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="study trials that did not end normally or whose files do not match their sidecars (the "
        "report lists them); refused by default",
    )
    s.add_argument("--json", action="store_true", help="print study.json instead of the table")
    s.add_argument(
        "--bench",
        nargs="?",
        type=int,
        const=36,
        metavar="TRIALS",
        help="instead: time the ablation on TRIALS synthetic trials of 200 s (default 36), the Gram "
        "way and the scikit-learn way, and print both times and the ratio",
    )
    s.add_argument("--bench-seconds", type=positive_number, default=200.0, metavar="S", help=argparse.SUPPRESS)
    s.set_defaults(func=cmd_study)


def cmd_campaign(args: argparse.Namespace) -> int:
    trials = _campaign.plan(
        args.preset,
        duration_s=args.duration,
        seed=args.seed,
        topologies=_names(args.topologies, "--topologies", TOPOLOGIES) if args.topologies else None,
        waveforms=_names(args.waveforms, "--waveforms", WAVEFORMS) if args.waveforms else None,
        p0s_psi=_floats(args.p0, "--p0") if args.p0 else None,
        pmaxes_psi=_floats(args.pmax, "--pmax") if args.pmax else None,
    )
    if args.mocap and not args.port:
        raise PneumaError("--mocap goes with --port (the virtual rig brings its own mocap stream)")
    if args.port and (args.speed or args.jobs or args.backend != "native"):
        raise PneumaError(
            "--speed, --jobs and --backend are virtual-rig options; a real rig records one trial at a time in real time"
        )
    if args.jobs is not None and args.jobs < 1:
        raise PneumaError(f"--jobs {args.jobs}: expected 1 or more")
    if args.list:
        for t in trials:
            status, why = _campaign.trial_status(args.folder, t) if args.folder.is_dir() else ("todo", None)
            print(f"{status:10s} {_campaign.describe_plan([t])}" + (f" ({why})" if why else ""))
        return 0
    rig = _campaign.Rig(port=args.port, mocap_url=args.mocap, backend=args.backend, speed=args.speed, jobs=args.jobs)
    started = time.monotonic()
    result = _campaign.run_campaign(args.folder, trials, rig, preset=args.preset)
    took = time.monotonic() - started
    print(
        f"{args.folder}: {len(result.recorded)} recorded, {len(result.skipped)} already there, "
        f"{len(result.failed)} incomplete, in {took:.0f} s; manifest {args.folder / _campaign.MANIFEST}"
    )
    if result.failed:
        print(
            f"incomplete: {', '.join(result.failed)}: run the same command again to record them again", file=sys.stderr
        )
        return 1
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    if args.bench is not None:
        if args.bench < 1:
            raise PneumaError(f"--bench {args.bench}: expected 1 or more trials")
        bench(args.bench, args.bench_seconds)
        return 0
    if not args.trials:
        raise PneumaError("give the trials to study: host study DIR (a campaign folder) or trial files")
    if args.figures:
        figures.require()
    if args.out is not None and not args.overwrite:
        for name in ("report.md", "study.json"):
            if (args.out / name).exists():
                raise PneumaError(f"{args.out / name} exists: choose another --out, or pass --overwrite to replace it")
    log = None if args.json else (lambda line: print(line, file=sys.stderr))
    study = run_study(args.trials, log=log, allow_incomplete=args.allow_incomplete)
    command = "host study " + " ".join(shlex.quote(str(t)) for t in args.trials)
    if args.json:
        print(json.dumps(report.to_json(study, command), indent=1, allow_nan=False))
    else:
        print(report.to_text(study))
    if args.out is not None:
        if args.figures is None:
            if not figures.available():
                print("host study: no figures: matplotlib is not installed (pip install matplotlib)", file=sys.stderr)
        title = args.title or f"Study of {', '.join(str(t) for t in args.trials)}"
        written = report.write_report(
            study, args.out, overwrite=args.overwrite, figures=args.figures, title=title, command=command
        )
        print(f"wrote {', '.join(str(p) for p in written)}", file=sys.stderr)
    return 0
