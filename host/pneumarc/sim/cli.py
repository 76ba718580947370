"""``host sim``: serve the virtual rig (or benchmark it) from the command line.

A thin wrapper over :class:`pneumarc.sim.rig.VirtualRig`: stdout gets exactly two lines, the
serial URL and the mocap URL, then the rig serves until SIGINT or SIGTERM; everything else goes
to stderr; stdin takes the operator's actions, one a line. ``sim/README.md`` says how ``host
flash --port`` reflashes its board (:mod:`pneumarc.sim.rigs`) and what the bench faults do.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pneumarc.errors import PneumaError
from pneumarc.sim import natnet_server, rigs
from pneumarc.sim.board import BACKENDS, board_command
from pneumarc.sim.faults import LinkFaultRates, check_direction, check_rate
from pneumarc.sim.plant import P0_MAX_PSI, P0_MIN_PSI, POUCHES, TOPOLOGIES
from pneumarc.sim.rig import MAX_EXTRA_DEVICES, RIG_DEVICES, MocapOptions, VirtualRig, check_speed
from pneumarc.sim.signal_chain import SensorFault

EPILOG = """\
examples:
  host sim --backend native --topology sealed --p0 2
  host sim --backend avr --topology coupled --p0 3 --seed 7 --motive-csv take.csv
  host sim --p0 1 --drop d2h:1e-4 --nack 0x49:5:6 --stall 10:2
  host sim --sensor-offset 3:0.5 --sensor-gain 2:1.1 --leak 4:120 --missing 0x49   # a faulty bench
  host sim --speed 4                 # steady pace, for a host that aligns streams by receive time
  host sim --bench 20
  host flash --port socket://127.0.0.1:PORT --model models/m1   # new readout weights on this rig

the first line of stdout is the serial port (open it with pyserial's serial_for_url), the
second the mocap stream, natnet://HOST:DATA_PORT?command_port=N&bitstream=M.m: NatNet frames
arrive as UDP datagrams on DATA_PORT, commands go to HOST:command_port. Fault times are
seconds of simulated time since the rig started; I2C addresses are hex (0x48, 0x49 ADCs;
0x60-0x62 DACs). See sim/README.md for how device, mocap and receive times relate.

operator actions, one a line on stdin (the lab's hands on the sensing column's valves):
  vent         the column open to the room: every pouch at 0 psi gauge
  charge PSI   the column on a pressure source at PSI, valves open: every pouch held at PSI
  seal         the valves closed: the column keeps its charge and leaks as the twin models
the rig starts charged at --p0 and sealed; end of stdin leaves it serving.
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
    "--sensor-offset": "P:PSI",
    "--sensor-gain": "P:FACTOR",
    "--leak": "P:TAU_S",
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


def _pouch(text: str, option: str) -> int:
    try:
        pouch = int(text)
    except ValueError:
        pouch = 0
    if not 1 <= pouch <= POUCHES:
        raise PneumaError(f"{option}: {text!r} is not a pouch: expected {FORMATS[option]} with P in 1..{POUCHES}")
    return pouch


# What the value of each per-pouch option must be, for its error message.
_POUCH_VALUES: dict[str, tuple[str, Callable[[float], bool]]] = {
    "--sensor-offset": ("PSI a finite number of psi", math.isfinite),
    "--sensor-gain": ("FACTOR a finite number of 0 or more", lambda v: v >= 0.0 and math.isfinite(v)),
    "--leak": ("TAU_S a number of seconds above 0 (inf: no leak)", lambda v: v > 0.0),
}


def _per_pouch(values: list[str], option: str) -> dict[int, float]:
    """``P:VALUE`` options, one per pouch."""
    out: dict[int, float] = {}
    for text in values:
        pouch_text, value_text = _split(text, option, 2)
        pouch = _pouch(pouch_text, option)
        if pouch in out:
            raise PneumaError(f"{option}: pouch {pouch} given twice")
        what, valid = _POUCH_VALUES[option]
        try:
            value = float(value_text)
        except ValueError:
            value = math.nan
        if not valid(value):
            raise PneumaError(f"{option}: expected {FORMATS[option]} with {what}, got {text!r}")
        out[pouch] = value
    return out


def sensor_faults(offsets: list[str], gains: list[str]) -> dict[int, SensorFault]:
    """``--sensor-offset P:PSI`` and ``--sensor-gain P:FACTOR`` as one fault per pouch."""
    offset_of = _per_pouch(offsets, "--sensor-offset")
    gain_of = _per_pouch(gains, "--sensor-gain")
    return {
        p: SensorFault(offset_psi=offset_of.get(p, 0.0), gain=gain_of.get(p, 1.0))
        for p in sorted({*offset_of, *gain_of})
    }


def leaks(values: list[str]) -> dict[int, float]:
    """``--leak P:TAU_S``: pouch -> the time constant (s) its sealed charge leaks with."""
    return _per_pouch(values, "--leak")


def addresses(values: list[str], option: str) -> list[int]:
    """``--missing ADDR`` and the like: 7-bit I2C addresses."""
    out = []
    for text in values:
        try:
            addr = int(text, 0)
        except ValueError:
            addr = -1
        if not 0 <= addr < 0x80:
            raise PneumaError(f"{option}: {text!r} is not a 7-bit I2C address (0x00..0x7F, e.g. 0x49)")
        out.append(addr)
    return out


def read_operator_lines(fd: int, act: Callable[[str], None], warn: Callable[[str], None]) -> None:
    """Hands each line read from ``fd`` to ``act`` (a PneumaError becomes one ``warn`` line) until
    end of file. A background job's read of its terminal fails (EIO, SIGTTIN being ignored): it
    waits for the job to come to the foreground instead of stopping the rig."""
    pending = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except InterruptedError:
            continue
        except OSError as e:
            if e.errno == errno.EIO and os.isatty(fd):
                time.sleep(0.5)
                continue
            return
        if not chunk:
            return
        *lines, pending = (pending + chunk).split(b"\n")
        for raw in lines:
            line = raw.decode("utf-8", "replace").strip()
            if not line:
                continue
            try:
                act(line)
            except PneumaError as e:
                warn(str(e))


def start_operator_reader(rig: VirtualRig, fd: int = 0) -> threading.Thread | None:
    """Reads operator actions from ``fd`` (stdin) in a daemon thread; None when there is no ``fd``."""
    try:
        os.fstat(fd)
    except OSError:
        return None
    if hasattr(signal, "SIGTTIN") and os.isatty(fd):
        signal.signal(signal.SIGTTIN, signal.SIG_IGN)  # `host sim &` in a shell: EIO, not a stopped rig
    thread = threading.Thread(
        target=read_operator_lines, args=(fd, rig.operator, rig.log), name="host-sim-operator", daemon=True
    )
    thread.start()
    return thread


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
        "--eeprom",
        type=Path,
        default=None,
        metavar="PATH",
        help="the file that holds the board's EEPROM, created at its first write (default: beside the "
        "board image: build/sim/board_native.eeprom, or FIRMWARE.elf.eeprom for avr)",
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
        "--missing",
        action="append",
        default=[],
        metavar="ADDR",
        help="the I2C device at ADDR is absent from power-up (it NACKs)",
    )
    faults.add_argument(
        "--extra-device",
        action="append",
        default=[],
        metavar="ADDR",
        help="an unexpected I2C device at ADDR from power-up: it ACKs its address, nothing else (at most 3)",
    )
    bench = p.add_argument_group("bench faults (P is a pouch, 1..5)")
    bench.add_argument(
        "--sensor-offset",
        action="append",
        default=[],
        metavar="P:PSI",
        help="pouch P's transducer reads PSI high (its 0.5-4.5 V line shifted by PSI x 4 V / 30 psi)",
    )
    bench.add_argument(
        "--sensor-gain",
        action="append",
        default=[],
        metavar="P:FACTOR",
        help="pouch P's transducer span scaled by FACTOR (V = 0.5 V + FACTOR x psi x 4 V / 30 psi)",
    )
    bench.add_argument(
        "--leak",
        action="append",
        default=[],
        metavar="P:TAU_S",
        help="pouch P's sealed charge leaks with time constant TAU_S seconds (the twin's: 42-96 min)",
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
    faults = sensor_faults(args.sensor_offset, args.sensor_gain)
    leak_tau_s = leaks(args.leak)
    missing = addresses(args.missing, "--missing")
    extra = addresses(args.extra_device, "--extra-device")
    own = [a for a in extra if a in RIG_DEVICES]
    if own:
        raise PneumaError(
            f"--extra-device: 0x{own[0]:02X} is one of the rig's own devices "
            f"({', '.join(f'0x{a:02X}' for a in RIG_DEVICES)}): expected another ADDR"
        )
    if len(set(extra)) > MAX_EXTRA_DEVICES:
        raise PneumaError(f"--extra-device: at most {MAX_EXTRA_DEVICES} extra devices, got {len(set(extra))}")
    speed = None if args.speed is None else check_speed(args.speed, "--speed")
    if args.realtime:
        if speed not in (None, 1.0):
            raise PneumaError(f"--realtime is --speed 1: give one of them, not both (got --speed {args.speed:g})")
        speed = 1.0
    stop = threading.Event()
    # The board runs a copy of its image that `host flash` may replace (pneumarc.sim.rigs).
    image = board_command(args.backend, args.firmware)
    eeprom = args.eeprom if args.eeprom is not None else rigs.default_eeprom(args.backend, image)
    command = rigs.prepare(args.backend, image)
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
            sensor_faults=faults,
            leak_tau_s=leak_tau_s,
            missing=missing,
            extra_devices=extra,
            eeprom_path=eeprom,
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
        start_operator_reader(rig)
        rig.serve(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        try:
            rig.close()
        finally:
            rigs.release(rig.serial_url)
    return 0
