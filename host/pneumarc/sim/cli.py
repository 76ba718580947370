"""``host sim``: serve the virtual rig (or benchmark it) from the command line.

A thin wrapper over :class:`pneumarc.sim.rig.VirtualRig`: stdout gets exactly two lines, the
serial URL and the mocap URL, then the rig serves until SIGINT or SIGTERM; everything else goes
to stderr. ``sim/README.md`` says how ``host flash --port`` reflashes its board (:mod:`pneumarc.sim.rigs`).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pneumarc.errors import PneumaError
from pneumarc.sim import natnet_server, rigs
from pneumarc.sim.board import BACKENDS, board_command
from pneumarc.sim.faults import LinkFaultRates, check_direction, check_rate
from pneumarc.sim.plant import P0_MAX_PSI, P0_MIN_PSI, TOPOLOGIES
from pneumarc.sim.rig import MocapOptions, VirtualRig, check_speed

EPILOG = """\
examples:
  host sim --backend native --topology sealed --p0 2
  host sim --backend avr --topology coupled --p0 3 --seed 7 --motive-csv take.csv
  host sim --p0 1 --drop d2h:1e-4 --nack 0x49:5:6 --stall 10:2
  host sim --speed 4                 # steady pace, for a host that aligns streams by receive time
  host sim --bench 20
  host flash --port socket://127.0.0.1:PORT --model models/m1   # new readout weights on this rig

the first line of stdout is the serial port (open it with pyserial's serial_for_url), the
second the mocap stream, natnet://HOST:DATA_PORT?command_port=N&bitstream=M.m: NatNet frames
arrive as UDP datagrams on DATA_PORT, commands go to HOST:command_port. Fault times are
seconds of simulated time since the rig started; I2C addresses are hex (0x48, 0x49 ADCs;
0x60-0x62 DACs). See sim/README.md for how device, mocap and receive times relate.
"""


# The value formats of the fault options, for their error messages.
FORMATS = {
    "--drop": "DIR:RATE",
    "--corrupt": "DIR:RATE",
    "--drop-at": "DIR:T[:COUNT]",
    "--corrupt-at": "DIR:T[:COUNT]",
    "--nack": "ADDR:T[:T_END]",
    "--adc-stuck": "ADDR:T[:T_END]",
    "--stall": "T:SECONDS",
}


def _split(text: str, option: str, parts: int, optional: int = 0) -> list[str]:
    fields = text.split(":")
    if not parts - optional <= len(fields) <= parts:
        raise PneumaError(f"{option}: expected {FORMATS[option]}, got {text!r}")
    return fields


def _number(text: str, what: str, kind: Callable[[str], Any] = float) -> Any:
    try:
        return kind(text)
    except ValueError:
        raise PneumaError(f"{what}: {text!r} is not a number") from None


def _addr(text: str, what: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise PneumaError(f"{what}: {text!r} is not an I2C address (e.g. 0x49)") from None


def link_rates(drops: list[str], corrupts: list[str]) -> LinkFaultRates:
    """``--drop DIR:RATE`` / ``--corrupt DIR:RATE`` as rates per direction."""
    rates = LinkFaultRates()
    for option, values, prefix in (("--drop", drops, "drop"), ("--corrupt", corrupts, "corrupt")):
        for text in values:
            direction, rate = _split(text, option, 2)
            direction = check_direction(direction)
            setattr(rates, f"{prefix}_{direction}", check_rate(_number(rate, option), f"{option} {direction}"))
    return rates


def fault_plan(args: argparse.Namespace) -> list[tuple[str, tuple, dict]]:
    """The timed fault options as (VirtualRig method, args, kwargs), checked before the rig starts."""
    plan: list[tuple[str, tuple, dict]] = []
    for option, values, method in (
        ("--drop-at", args.drop_at, "drop_bytes"),
        ("--corrupt-at", args.corrupt_at, "corrupt_bytes"),
    ):
        for text in values:
            fields = _split(text, option, 3, optional=1)
            count = _number(fields[2], option, int) if len(fields) == 3 else 1
            plan.append((method, (check_direction(fields[0]),), {"count": count, "at_s": _number(fields[1], option)}))
    for option, values, method in (("--nack", args.nack, "nack"), ("--adc-stuck", args.adc_stuck, "adc_stuck")):
        for text in values:
            fields = _split(text, option, 3, optional=1)
            until = _number(fields[2], option) if len(fields) == 3 else None
            plan.append((method, (_addr(fields[0], option),), {"at_s": _number(fields[1], option), "until_s": until}))
    for t in args.reset_at:
        plan.append(("reset_board", (), {"at_s": t}))
    for text in args.stall:
        at, seconds = _split(text, "--stall", 2)
        plan.append(("stall", (_number(seconds, "--stall"),), {"at_s": _number(at, "--stall")}))
    return plan


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sim",
        help="serve the virtual rig: the firmware on a simulated board, the lab's twin as the arm",
        description="Serve the virtual rig: the real firmware on a simulated board (native or simavr),\n"
        "the lab's calibrated twin of the arm as the plant, the firmware's UART on a TCP port and\n"
        "the motion capture as a NatNet stream.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rig = p.add_argument_group("rig")
    rig.add_argument(
        "--backend",
        choices=BACKENDS,
        default="native",
        help="native: the firmware core built for the PC; avr: the Mega image under simavr (default: native)",
    )
    rig.add_argument(
        "--topology", choices=TOPOLOGIES, default="sealed", help="sensing-column plumbing (default: sealed)"
    )
    rig.add_argument(
        "--p0",
        type=float,
        default=2.0,
        metavar="PSI",
        help=f"sensing-column charge, {P0_MIN_PSI:g}-{P0_MAX_PSI:g} psi as calibrated (default: 2)",
    )
    rig.add_argument("--seed", type=int, default=None, help="seed of the twin's noise and the link faults")
    rig.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="X",
        help="run at a steady X times real time (X > 0, e.g. 4), client or not; still stops for "
        "a client that does not read, and warns when the machine cannot keep up (default: as "
        "fast as the client reads; real time without a client)",
    )
    rig.add_argument("--realtime", action="store_true", help="the same as --speed 1")
    rig.add_argument(
        "--firmware",
        type=Path,
        default=None,
        metavar="ELF",
        help="avr backend: the image to run (default: the Mega image that make -C sim avr builds)",
    )
    rig.add_argument(
        "--serial-port",
        type=int,
        default=0,
        metavar="PORT",
        help="TCP port of the serial port on 127.0.0.1 (default: 0, any free port)",
    )
    mocap = p.add_argument_group("mocap")
    mocap.add_argument(
        "--mocap-port",
        type=int,
        default=natnet_server.DEFAULT_DATA_PORT,
        metavar="PORT",
        help="UDP port on 127.0.0.1 that NatNet frames go to (default: %(default)s; 0: a free one, "
        "printed in the second line)",
    )
    mocap.add_argument(
        "--natnet-command-port",
        type=int,
        default=natnet_server.DEFAULT_COMMAND_PORT,
        metavar="PORT",
        help="NatNet command port (default: %(default)s; 0: any free port)",
    )
    mocap.add_argument(
        "--natnet-version", default="4", metavar="VERSION", help="NatNet bitstream: 4 (= 4.1, default), 3 (= 3.1), 3.0"
    )
    mocap.add_argument(
        "--natnet-unicast",
        action="store_true",
        help="also send frames to each client that connects on the command port",
    )
    mocap.add_argument(
        "--mocap-hz", type=int, default=100, metavar="HZ", help="mocap frame rate, a divisor of 100 (default: 100)"
    )
    mocap.add_argument(
        "--mocap-latency-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="send each frame this much simulated time after its exposure (default: 0)",
    )
    mocap.add_argument(
        "--mocap-clock-offset",
        type=float,
        default=1000.0,
        metavar="S",
        help="mocap clock = simulated time + this (default: 1000 s)",
    )
    mocap.add_argument(
        "--motive-csv",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the rigid bodies as a Motive CSV export (format 1.23)",
    )
    faults = p.add_argument_group("faults (DIR is h2d or d2h; T in simulated seconds)")
    faults.add_argument(
        "--drop", action="append", default=[], metavar="DIR:RATE", help="drop link bytes with this probability per byte"
    )
    faults.add_argument(
        "--corrupt",
        action="append",
        default=[],
        metavar="DIR:RATE",
        help="corrupt link bytes with this probability per byte",
    )
    faults.add_argument(
        "--drop-at",
        action="append",
        default=[],
        metavar="DIR:T[:COUNT]",
        help="drop COUNT bytes (default 1) from time T",
    )
    faults.add_argument(
        "--corrupt-at",
        action="append",
        default=[],
        metavar="DIR:T[:COUNT]",
        help="corrupt COUNT bytes (default 1) from time T",
    )
    faults.add_argument(
        "--nack",
        action="append",
        default=[],
        metavar="ADDR:T[:T_END]",
        help="the I2C device at ADDR stops answering at T (until T_END)",
    )
    faults.add_argument(
        "--adc-stuck",
        action="append",
        default=[],
        metavar="ADDR:T[:T_END]",
        help="the ADS1115 at ADDR never finishes a conversion from T (until T_END)",
    )
    faults.add_argument(
        "--reset-at", action="append", default=[], type=float, metavar="T", help="power-cycle the board at T"
    )
    faults.add_argument(
        "--stall",
        action="append",
        default=[],
        metavar="T:SECONDS",
        help="freeze the board at T for SECONDS of wall time",
    )
    p.add_argument(
        "--bench",
        type=float,
        default=None,
        metavar="SECONDS",
        help="instead of serving: run SECONDS of simulated time on both backends as fast as "
        "possible and report the speed and where the time goes",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.bench is not None:
        from pneumarc.sim.bench import bench_report

        print(bench_report(args.bench, topology=args.topology, p0_psi=args.p0, seed=args.seed))
        return 0
    mocap = MocapOptions(
        data_port=args.mocap_port,
        command_port=args.natnet_command_port,
        version=natnet_server.parse_version(args.natnet_version),
        rate_hz=args.mocap_hz,
        latency_ms=args.mocap_latency_ms,
        clock_offset_s=args.mocap_clock_offset,
        motive_csv=args.motive_csv,
        unicast=args.natnet_unicast,
    )
    plan = fault_plan(args)
    rates = link_rates(args.drop, args.corrupt)
    speed = None if args.speed is None else check_speed(args.speed, "--speed")
    if args.realtime:
        if speed not in (None, 1.0):
            raise PneumaError(f"--realtime is --speed 1: give one of them, not both (got --speed {args.speed:g})")
        speed = 1.0
    stop = threading.Event()
    # The board runs a copy of its image that `host flash` may replace (pneumarc.sim.rigs).
    command = rigs.prepare(args.backend, board_command(args.backend, args.firmware))
    try:
        rig = VirtualRig(
            args.backend,
            args.topology,
            args.p0,
            seed=args.seed,
            speed=speed,
            serial_port=args.serial_port,
            mocap=mocap,
            link_faults=rates,
            command=command,
        )
    except BaseException:
        rigs.release(None)
        raise
    previous = {}
    try:
        rigs.register(rig.serial_url, args.backend, command)
        for method, fargs, kwargs in plan:
            getattr(rig, method)(*fargs, **kwargs)
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
        print(rig.serial_url)
        print(rig.mocap_url)
        sys.stdout.flush()
        rig.serve(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        try:
            rig.close()
        finally:
            rigs.release(rig.serial_url)
    return 0
