"""``host import``: the lab's logs into trial files, a thin wrapper over :func:`import_log`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.importer.log_import import DEFAULT_MAX_GAP_S, import_log
from pneumarc.importer.mapping import TOPOLOGIES, preset_names, preset_text
from pneumarc.trial import read_trial

EPILOG = """\
examples:
  host import circular_1-sensing-column.csv --preset oct16-raw --out trials/oct16_circular
  host import Experiment_1.csv --preset oct25-cleaned --out trials/oct25_1 --waveform axial
  host import my_log.csv --mapping my_layout.toml --out trials/x --topology sealed --p0 2
  host import --print-preset oct16-raw > my_layout.toml     # a mapping to start from

presets: {presets}. The start-up rows (before every pouch column has reported) are dropped;
repeated mocap rows collapse to one frame each, interpolated onto the rows within --max-gap.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "import",
        help="convert a lab log (CSV) into a trial file, with an explicit column mapping",
        description="Convert one of the lab's logs into a PneumaRC trial (NAME.csv, NAME.json,\n"
        "NAME.mocap.csv; shared/trial_format.md). Which columns are the five sensing-column pouches,\n"
        "the commands of segments 2-4 and the rigid bodies comes from a preset or a mapping file.",
        epilog=EPILOG.format(presets=", ".join(preset_names())),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("src", nargs="?", type=Path, metavar="SRC", help="the log, a CSV file")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--preset", metavar="NAME", help=f"a shipped layout: {', '.join(preset_names())}")
    which.add_argument("--mapping", type=Path, metavar="FILE.toml", help="a mapping file of your own")
    which.add_argument("--print-preset", metavar="NAME", help="print a preset's TOML (to start a mapping) and exit")
    p.add_argument("--out", metavar="PATH", help="the trial to write: PATH.csv, PATH.json, PATH.mocap.csv")
    p.add_argument("--overwrite", action="store_true", help="replace an existing trial at --out")
    p.add_argument("--max-gap", type=float, default=DEFAULT_MAX_GAP_S, metavar="S",
                   help="never interpolate mocap across more than this (default: %(default)s s)")
    meta = p.add_argument_group("trial metadata the log does not record (default: the preset's, else unknown)")
    meta.add_argument("--topology", choices=TOPOLOGIES, help="sensing-column plumbing")
    meta.add_argument("--p0", type=float, metavar="PSI", help="sensing-column charge P0")
    meta.add_argument("--waveform", metavar="NAME", help="axial, circular, triangular, ... (default: from the "
                      "file name when the preset says how)")
    meta.add_argument("--pmax", type=float, metavar="PSI", help="the waveform's maximum commanded pressure")
    meta.add_argument("--period", type=float, metavar="S", help="the waveform's period")
    bodies = p.add_argument_group("bending angle")
    bodies.add_argument("--reference-body", metavar="N|world", help="reference rigid body (default: the preset's)")
    bodies.add_argument("--tip-body", type=int, metavar="N", help="tip rigid body (default: the preset's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.print_preset:
        sys.stdout.write(preset_text(args.print_preset))
        return 0
    if args.src is None:
        raise PneumaError("give the log to import: host import SRC --preset NAME --out PATH")
    if not (args.preset or args.mapping):
        raise PneumaError(f"say how to read {args.src}: --preset NAME ({', '.join(preset_names())}) "
                          "or --mapping FILE.toml")
    if not args.out:
        raise PneumaError("give the trial to write: --out PATH")
    out = import_log(args.src, args.out, args.preset or args.mapping, overwrite=args.overwrite,
                     max_gap_s=args.max_gap, topology=args.topology, p0_psi=args.p0, waveform=args.waveform,
                     pmax_psi=args.pmax, period_s=args.period, reference_body=args.reference_body,
                     tip_body=args.tip_body)
    print(summary(out))
    return 0


def summary(path: str | Path) -> str:
    """A few lines on an imported trial: rows, dropped start-up rows, mocap rate and validity, theta range."""
    trial = read_trial(path)
    c, m, t = trial.meta["counts"], trial.meta["mocap"], trial.meta["trial"]
    lines = [f"{trial.paths.csv}: {c['rows']} rows over {t['duration_s']:.1f} s from {c['source_rows']} in "
             f"{trial.meta['source']['file']} ({c['start_rows_dropped']} start-up rows dropped)"]
    rate = trial.meta["source"].get("pouch_update_rate_hz")
    if rate is not None:
        lines.append(f"  pouches: new values on {c['pouch_updates']} rows ({rate:.1f} Hz); the other rows repeat them")
    theta = trial.theta_deg()
    if m["bodies"]:
        rng = (f"theta {np.nanmin(theta):.2f} to {np.nanmax(theta):.2f} deg" if np.isfinite(theta).any()
               else "no valid theta")
        rate = m.get("distinct_rate_hz")
        lines.append(f"  mocap: {c['mocap_rows']} frames ({rate:.1f} Hz distinct), valid on "
                     f"{100 * m['valid_fraction']:.1f} % of rows; {rng}")
    lines.append("  trial: " + ", ".join(f"{k} {t[k]}" for k in ("topology", "p0_psi", "waveform", "pmax_psi")))
    return "\n".join(lines)
