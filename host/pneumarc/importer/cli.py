"""``host import``: the lab's logs into trial files, a thin wrapper over :func:`import_log`."""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.importer.h5_archive import is_hdf5, list_experiments, read_experiment
from pneumarc.importer.infer import evidence_lines
from pneumarc.importer.log_import import DEFAULT_MAX_GAP_S, import_log, parse_log
from pneumarc.importer.mapping import TOPOLOGIES, mapping_from_dict, mapping_toml, preset_names, preset_text
from pneumarc.importer.sanity import check, mocap_refusal
from pneumarc.trial import TrialPaths, read_trial

EPILOG = """\
examples:
  host import Experiment_1.csv --out trials/x1            # layout and sensing column inferred; evidence printed
  host import Experiment_1.csv --save-mapping x1.toml     # only infer and keep the mapping (no trial written)
  host import experiments/2025_November.h5 --list
  host import experiments/2025_November.h5 --exp exp_041_axial_Nov12_15h17m --out trials/
  host import experiments/2025_November.h5 --all --out trials/nov
  host import circular_1-sensing-column.csv --preset oct16-raw --out trials/oct16_circular
  host import Experiment_1.csv --preset oct25-cleaned --out trials/oct25_1 --waveform axial
  host import my_log.csv --mapping my_layout.toml --out trials/x --topology sealed --p0 2
  host import --print-preset oct16-raw > my_layout.toml     # a mapping to start from

Without --preset/--mapping the columns are recognised by the lab's names (pd_A, pm_A_C, pm_N,
mocap_N_x, mocapN_x, mocap_1..21, the cleaned long names) and the sensing column's five channels are
the ones that move together (shared/trial_format.md, "Import"); an unclear choice is refused with the
candidates. Sanity findings (dead channels, mocap, rate, sample-and-hold) are printed and recorded in
the trial's metadata (sanity); a log without any valid mocap is refused unless --no-mocap-ok.
presets: {presets}. The start-up rows (before every pouch column has reported) are dropped;
repeated mocap rows collapse to one frame each, interpolated onto the rows within --max-gap.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "import",
        help="convert a lab log (CSV, or an HDF5 archive's experiments) into trial files",
        description="Convert one of the lab's logs into a PneumaRC trial (NAME.csv, NAME.json,\n"
        "NAME.mocap.csv; shared/trial_format.md). Which columns are the five sensing-column pouches,\n"
        "the commands of segments 2-4 and the rigid bodies is inferred from the log, or comes from a\n"
        "preset or a mapping file.",
        epilog=EPILOG.format(presets=", ".join(preset_names())),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("src", nargs="?", type=Path, metavar="SRC", help="the log: a CSV file, or an HDF5 archive (.h5)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--preset", metavar="NAME", help=f"a shipped layout: {', '.join(preset_names())}")
    which.add_argument("--mapping", type=Path, metavar="FILE.toml", help="a mapping file of your own")
    which.add_argument("--print-preset", metavar="NAME", help="print a preset's TOML (to start a mapping) and exit")
    p.add_argument(
        "--out",
        metavar="PATH",
        help="the trial to write: PATH.csv, PATH.json, PATH.mocap.csv "
        "(for an archive: the folder of the trials, one per experiment)",
    )
    p.add_argument(
        "--save-mapping",
        type=Path,
        metavar="FILE.toml",
        help="write the mapping used (inferred or given) as a mapping file for --mapping",
    )
    p.add_argument(
        "--no-mocap-ok",
        action="store_true",
        help="import a log that has no valid mocap at all (the trial then has no theta)",
    )
    h5 = p.add_argument_group("HDF5 archives (experiments/YYYY_Month.h5)")
    h5.add_argument("--list", action="store_true", help="list the archive's experiments and exit")
    one = h5.add_mutually_exclusive_group()
    one.add_argument("--exp", metavar="NAME", help="import this experiment")
    one.add_argument("--all", action="store_true", help="import every experiment")
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing trial at --out (and a --save-mapping file)"
    )
    p.add_argument(
        "--max-gap",
        type=float,
        default=DEFAULT_MAX_GAP_S,
        metavar="S",
        help="never interpolate mocap across more than this (default: %(default)s s)",
    )
    meta = p.add_argument_group("trial metadata the log does not record (default: the preset's, else unknown)")
    meta.add_argument("--topology", choices=TOPOLOGIES, help="sensing-column plumbing")
    meta.add_argument("--p0", type=float, metavar="PSI", help="sensing-column charge P0")
    meta.add_argument(
        "--waveform",
        metavar="NAME",
        help="axial, circular, triangular, ... (default: from the file name when the preset says how)",
    )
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
        raise PneumaError("give the log to import: host import SRC --out PATH")
    if args.save_mapping and args.save_mapping.exists() and not args.overwrite:  # before anything is written
        raise PneumaError(f"{args.save_mapping} exists: choose another --save-mapping file, or pass --overwrite")
    if is_hdf5(args.src) or args.list or args.exp or args.all:
        return _run_archive(args)
    if not args.out and not args.save_mapping:
        raise PneumaError("give the trial to write: --out PATH")
    mapping = args.preset or args.mapping
    if not args.out:  # only infer (or check) the mapping and keep it
        log = parse_log(args.src, mapping, max_gap_s=args.max_gap)
        if log.evidence:
            print("\n".join([f"{args.src}: mapping inferred", *evidence_lines(log.evidence)]))
        _save_mapping(args.save_mapping, log.mapping, str(args.src), args.overwrite)
        return 0
    out = _import_one(args, args.src, args.out, mapping)
    if args.save_mapping:
        _save_mapping(args.save_mapping, _mapping_of(out), str(args.src), args.overwrite)
    return 0


def _import_one(
    args: argparse.Namespace, src: Path, out: str | Path, mapping: Any, table: Any = None, archive: Any = None
) -> Path:
    path = import_log(
        src,
        out,
        mapping,
        overwrite=args.overwrite,
        max_gap_s=args.max_gap,
        topology=args.topology,
        p0_psi=args.p0,
        waveform=args.waveform,
        pmax_psi=args.pmax,
        period_s=args.period,
        reference_body=args.reference_body,
        tip_body=args.tip_body,
        no_mocap_ok=args.no_mocap_ok,
        table=table,
        archive=archive,
    )
    print(summary(path))
    return path


def _mapping_of(trial: Path) -> Any:
    """The mapping a trial was imported with, from its metadata."""
    src = read_trial(trial).meta["source"]
    origin = (
        "inferred"
        if src.get("inferred")
        else f"preset {src['preset']}"
        if src.get("preset")
        else (src.get("mapping_file") or "")
    )
    return mapping_from_dict(src["mapping"], origin=origin)


def _save_mapping(path: Path, mapping: Any, src: str, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise PneumaError(f"{path} exists: choose another --save-mapping file, or pass --overwrite")
    origin = "inferred by host import" if mapping.origin == "inferred" else f"from {mapping.origin}"
    text = mapping_toml(mapping, f"Mapping of {src}, {origin}; host import LOG --mapping {path.name} reads it.")
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as e:
        raise PneumaError(f"cannot write {path}: {e.strerror}") from None
    print(f"  mapping written to {path}")


def _run_archive(args: argparse.Namespace) -> int:
    if not is_hdf5(args.src):
        raise PneumaError(
            f"{args.src}: --list, --exp and --all are for HDF5 archives (.h5); a CSV log is imported with --out alone"
        )
    if args.list:
        exps = list_experiments(args.src)
        print(f"{args.src}: {len(exps)} experiments")
        for e in exps:
            print(
                f"  {e['name']}  rows {e['rows'] if e['rows'] is not None else '-'}  columns "
                f"{e['columns'] if e['columns'] is not None else '-'}  waveform {e['waveform'] or '-'}  "
                f"timestamp {e['timestamp'] or '-'}"
            )
        return 0
    if not (args.exp or args.all):
        raise PneumaError(f"{args.src} is an HDF5 archive: say what to import, --exp NAME or --all (--list lists them)")
    if not args.out:
        raise PneumaError("give the folder of the trials: --out DIR")
    if args.save_mapping and args.all:
        raise PneumaError("--save-mapping takes one experiment (--exp NAME), not --all")
    names = [e["name"] for e in list_experiments(args.src)] if args.all else [args.exp]
    if not names:
        raise PneumaError(f"{args.src}: the archive holds no experiments")
    out_dir = Path(args.out)
    tables = [read_experiment(args.src, n) for n in names]  # every experiment readable before any is written
    for name, (table, _) in zip(names, tables, strict=True):  # and importable: nothing is half done
        existing = TrialPaths.of(out_dir / name).existing()
        if existing and not args.overwrite:
            raise PneumaError(f"{existing[0]} exists: choose another --out, or pass --overwrite to replace it")
        refusal = (
            None
            if args.no_mocap_ok
            else mocap_refusal(
                check(parse_log(args.src, args.preset or args.mapping, max_gap_s=args.max_gap, table=table)),
                table.label,
            )
        )
        if refusal:
            raise PneumaError(refusal)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, (table, archive) in zip(names, tables, strict=True):
        path = _import_one(args, args.src, out_dir / name, args.preset or args.mapping, table, archive)
        if args.save_mapping:
            _save_mapping(args.save_mapping, _mapping_of(path), f"{args.src}:{name}", args.overwrite)
    return 0


def summary(path: str | Path) -> str:
    """A few lines on an imported trial: rows, dropped start-up rows, mocap rate and validity, theta range."""
    trial = read_trial(path)
    c, m, t = trial.meta["counts"], trial.meta["mocap"], trial.meta["trial"]
    lines = [
        f"{trial.paths.csv}: {c['rows']} rows over {t['duration_s']:.1f} s from {c['source_rows']} in "
        f"{trial.meta['source']['file']} ({c['start_rows_dropped']} start-up rows dropped)"
    ]
    rate = trial.meta["source"].get("pouch_update_rate_hz")
    if rate is not None:
        lines.append(f"  pouches: new values on {c['pouch_updates']} rows ({rate:.1f} Hz); the other rows repeat them")
    theta = trial.theta_deg()
    if m["bodies"]:
        rng = (
            f"theta {np.nanmin(theta):.2f} to {np.nanmax(theta):.2f} deg"
            if np.isfinite(theta).any()
            else "no valid theta"
        )
        rate = m.get("distinct_rate_hz")
        lines.append(
            f"  mocap: {c['mocap_rows']} frames ({rate:.1f} Hz distinct), valid on "
            f"{100 * m['valid_fraction']:.1f} % of rows; {rng}"
        )
    lines.append("  trial: " + ", ".join(f"{k} {t[k]}" for k in ("topology", "p0_psi", "waveform", "pmax_psi")))
    if trial.meta["source"].get("inference"):
        lines[1:1] = ["  mapping inferred from the log:", *evidence_lines(trial.meta["source"]["inference"])]
    for f in trial.meta.get("sanity") or []:
        lines += textwrap.wrap(
            f"WARNING {f['code']}: {f['message']}", 100, initial_indent="  ", subsequent_indent="    "
        )
    return "\n".join(lines)
