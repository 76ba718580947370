"""``host ports``, ``host info``, ``host monitor``, ``host record``: their parsers, thin wrappers over
:mod:`pneumarc.ports`, :mod:`pneumarc.device` and this package."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from pneumarc import ports as _ports
from pneumarc.cli_types import add_port_arguments, positive_number
from pneumarc.device import connect
from pneumarc.errors import PneumaError
from pneumarc.record import readout_provenance as _provenance
from pneumarc.record import session as _session

PORT_HELP = f"serial port or pyserial URL (default: ${_ports.PORT_ENV}, else the one Arduino plugged in)"

RECORD_EPILOG = """\
examples:
  host record --waveform circular --pmax 10 --topology sealed --p0 1 --mocap natnet://192.168.0.10:1511 --out t1
  host sim --speed 4 &   # a virtual rig: its two lines are the --port and the --mocap to give
  host record --port socket://127.0.0.1:40547 --mocap 'natnet://127.0.0.1:1511?command_port=1510' --out t1

writes t1.csv (one row per tick), t1.json (metadata) and t1.mocap.csv (the mocap stream); see
shared/trial_format.md. Ctrl-C stops the rig (DACs to zero) and keeps what was recorded.
"""


def _bodies(text: str) -> list[int | str]:
    out: list[int | str] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise PneumaError(f"--bodies: expected ids or names separated by commas, got {text!r}")
        out.append(int(part) if part.isdigit() else part)
    return out


def _warn(line: str) -> None:
    """A WARNING line (the board's calibration fell back to nominal) on stderr."""
    print(line, file=sys.stderr)


def cmd_ports(args: argparse.Namespace) -> int:
    found = _ports.list_ports()
    if not found:
        print("no serial ports found", file=sys.stderr)
        return 1
    for p in found:
        print(p.line())
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    url = _ports.resolve_port(args.port)
    with connect(url, no_reset=args.no_reset) as device:
        known = _provenance.find_readout(device.info.fields["weights_hash"])
        if args.json:
            print(
                json.dumps(
                    {**device.info.to_metadata(), "readout": _provenance.metadata(device.info.fields, known)}, indent=2
                )
            )
            if not device.info.calibration_valid:
                _warn(device.info.calibration_line())
        else:
            print(f"{url}:")
            print(device.info.summary())
            print("\n".join(_provenance.describe(device.info.fields, known)))
    return 0


class ProgressLine:
    """The progress bar (``host record``: on stdout): elapsed of duration, frame rate, drops, θ̂ and θ."""

    def __init__(self, stream: Any = sys.stderr, width: int = 24) -> None:
        self.stream, self.width = stream, width

    def __call__(self, p: _session.Progress) -> None:
        frac = min(1.0, p.elapsed_s / p.duration_s) if p.duration_s else 0.0
        bar = "#" * round(frac * self.width)
        hat = f"{p.theta_hat_deg:7.2f}" if p.theta_hat_deg is not None else "      -"
        theta = f"{p.theta_deg:7.2f}" if p.theta_deg is not None else "      -"
        bad = f"  bad mocap datagrams {p.bad_datagrams}" if p.bad_datagrams else ""
        self.stream.write(
            f"\r{p.elapsed_s:7.1f}/{p.duration_s:g} s [{bar:{self.width}s}] {p.frame_rate_hz:6.1f} "
            f"frames/s  drops {p.drops}{bad}  θ̂ {hat}°  θ {theta}°"
        )
        self.stream.flush()

    def end(self) -> None:
        self.stream.write("\n")


def cmd_record(args: argparse.Namespace) -> int:
    spec = _session.TrialSpec(
        waveform=args.waveform, pmax_psi=args.pmax, duration_s=args.duration, topology=args.topology, p0_psi=args.p0
    )
    spec.check()
    url = _ports.resolve_port(args.port)
    bodies = _bodies(args.bodies)
    mocap = _open_mocap(args.mocap, [*bodies, args.reference, args.tip])
    progress = None if args.no_progress else ProgressLine(sys.stdout)  # stderr: only why it failed
    try:
        result = _session.record_trial(
            url,
            args.out,
            spec,
            mocap=mocap,
            mocap_url=args.mocap if mocap else None,
            overwrite=args.overwrite,
            bodies=_record_bodies(mocap, bodies),
            reference_body=_record_body(mocap, args.reference),
            tip_body=_record_body(mocap, args.tip),
            max_gap_s=args.max_gap,
            progress=progress,
            notice=print,
            no_reset=args.no_reset,
            warning=_warn,
        )
    finally:
        if progress is not None:
            progress.end()
        if mocap is not None:
            mocap.close()
    print(_session.summary(result))  # stdout: the summary; stderr: why it stopped early
    if not result.complete:
        print(f"host record: incomplete: {result.stop_reason}", file=sys.stderr)
    return _session.exit_code(result)


def _open_mocap(url: str | None, bodies: list) -> Any:
    """The NatNet client for ``url`` with ``bodies`` (ids or names) selected; None for no mocap."""
    if not url or url == "none":
        return None
    from pneumarc.mocap.natnet_client import NatNetClient

    keys = list(dict.fromkeys(int(b) if str(b).isdigit() else b for b in bodies))
    return NatNetClient(url, keys)


def _record_body(mocap: Any, body: str | int) -> int:
    """A rigid body's id, looked up by name in the stream's model definitions when a name is given."""
    if mocap is not None:
        from pneumarc.mocap.frames import select_bodies

        return select_bodies(mocap.rigid_bodies, [int(body) if str(body).isdigit() else body], "mocap stream")[0]
    if not str(body).isdigit():
        raise PneumaError(f"rigid body {body!r}: names need a mocap stream to look them up; give an id")
    return int(body)


def _record_bodies(mocap: Any, bodies: list) -> list[int]:
    return list(dict.fromkeys(_record_body(mocap, b) for b in bodies))


def cmd_monitor(args: argparse.Namespace) -> int:
    from pneumarc.record import monitor as _monitor

    url = _ports.resolve_port(args.port)
    spec = None
    if args.waveform:
        spec = _session.TrialSpec(waveform=args.waveform, pmax_psi=args.pmax, duration_s=args.duration or 3600.0)
        spec.check()
    views: list = [_monitor.TerminalView()]
    if args.plot or (not args.no_plot and _monitor.display_available()):
        try:
            views.append(_monitor.PlotView())
        except PneumaError as e:
            if args.plot:
                raise
            print(f"host monitor: no live plot ({e})", file=sys.stderr)
    mocap = _open_mocap(args.mocap, [args.reference, args.tip])

    def show(snapshot: _monitor.Snapshot) -> None:
        for view in views:
            view(snapshot)

    try:
        frames = _monitor.monitor(
            url,
            show,
            mocap=mocap,
            duration_s=args.duration,
            waveform=spec,
            no_reset=args.no_reset,
            reference_body=_record_body(mocap, args.reference),
            tip_body=_record_body(mocap, args.tip),
            warning=_warn,
        )
    finally:
        if mocap is not None:
            mocap.close()
    print(f"{frames} frames", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ports", help="list serial ports, flagging the likely Arduino")
    p.set_defaults(func=cmd_ports)

    p = sub.add_parser(
        "info", help="firmware and protocol version, weights hash, sensor map, tick rate, bus scan, calibration record"
    )
    add_port_arguments(p, PORT_HELP)
    p.add_argument("--json", action="store_true", help="print the info frame as JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("monitor", help="live pressures, on-chip θ̂ and mocap θ (terminal, and a plot window)")
    add_port_arguments(p, PORT_HELP)
    p.add_argument("--mocap", metavar="URL", help="NatNet stream for θ, or none")
    p.add_argument("--reference", default="1", help="rigid body of the fixed reference (default 1)")
    p.add_argument("--tip", default="3", help="rigid body of the end effector (default 3)")
    p.add_argument("--waveform", choices=_session.WAVEFORMS, help="also run this waveform (default: just watch)")
    p.add_argument("--pmax", type=positive_number, default=10.0, metavar="PSI", help="its peak pressure (default 10)")
    p.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    plot = p.add_mutually_exclusive_group()
    plot.add_argument("--plot", action="store_true", help="open the live plot window (needs matplotlib)")
    plot.add_argument("--no-plot", action="store_true", help="terminal view only")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser(
        "record",
        help="run one trial and record telemetry with mocap ground truth",
        epilog=RECORD_EPILOG + "\n" + _session.EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_port_arguments(p, PORT_HELP)
    p.add_argument("--waveform", choices=_session.WAVEFORMS, default="circular", help="the paper's excitation")
    p.add_argument("--pmax", type=positive_number, default=10.0, metavar="PSI", help="peak pressure (default 10)")
    p.add_argument(
        "--duration",
        type=positive_number,
        default=_session.DEFAULT_DURATION_S,
        metavar="S",
        help="trial length in seconds (default 200, the paper's)",
    )
    p.add_argument("--topology", choices=_session.TOPOLOGIES, help="the sensing column as built (a hardware setting)")
    p.add_argument("--p0", type=float, metavar="PSI", help="the sealed column's charge (a hardware setting)")
    p.add_argument("--mocap", metavar="URL", help="NatNet stream, e.g. natnet://127.0.0.1:1511, or none")
    p.add_argument("--bodies", default="1,2,3", help="rigid bodies to record, ids or names (default 1,2,3)")
    p.add_argument("--reference", default="1", help="rigid body of the fixed reference (default 1)")
    p.add_argument("--tip", default="3", help="rigid body of the end effector (default 3)")
    p.add_argument(
        "--max-gap",
        type=positive_number,
        default=_session.DEFAULT_MAX_GAP_S,
        metavar="S",
        help="never interpolate mocap across a gap longer than this (default 0.1 s)",
    )
    p.add_argument(
        "--out", required=True, metavar="PATH", help="trial name: writes PATH.csv, PATH.json, PATH.mocap.csv"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing trial")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_record)
