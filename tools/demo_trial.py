#!/usr/bin/env python3
"""The main job on the virtual rig, until `host record` lands: one trial, end to end.

    python3 tools/demo_trial.py [--backend native|avr] [--topology sealed|coupled] [--p0 PSI]
                                [--seconds S] [--seed N]

Starts the virtual rig (the real firmware on a simulated board, the lab's calibrated twin as
the arm), connects to its serial port as a host would, starts the paper's circular waveform
(p_max 10 psi, f = 0.1 Hz), keeps the link alive with pings, and prints what came back:
the DAC codes, the five pouch pressures from the firmware's ADC counts, the on-chip estimate
and the twin's bending angle (the paper's Eq. 3), then the link's and the firmware's counters.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

from pneumarc.errors import PneumaError  # noqa: E402
from pneumarc.link import Link  # noqa: E402
from pneumarc.sim.plant import RB_TIP, RB_TOP, bending_angle_deg, to_motive  # noqa: E402
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig  # noqa: E402

ADC_LSB_V = 6.144 / 32768  # ADS1115 at +/-6.144 V (shared/calibration.md)
PSI_PER_VOLT = 30.0 / 4.0  # 0.5-4.5 V over 0-30 psi
CODES_PER_PSI = 136.5  # default regulator calibration


def counts_to_psi(counts: int) -> float:
    return (counts * ADC_LSB_V - 0.5) * PSI_PER_VOLT


def bending_deg(record: StepRecord) -> float:
    _, tip = to_motive(record.tip_pos, record.tip_quat)
    return bending_angle_deg((0.0, 0.0, 0.0, 1.0), tip)  # RB 1, the fixed top, is level


def run(backend: str, topology: str, p0: float, seconds: float, seed: int) -> int:
    records: dict[int, StepRecord] = {}
    rig = VirtualRig(backend, topology, p0, seed=seed, mocap=MocapOptions(data_port=9, command_port=0),
                     on_step=lambda r: records.__setitem__(r.device_us, r), log=lambda _line: None)
    t0 = time.monotonic()
    rig.start()
    try:
        with Link.open(rig.serial_url, timeout=0.5) as link:
            print(f"virtual rig: {backend} board, {topology} column, P0 = {p0:g} psi, twin seed {seed}")
            print(f"serial port {rig.serial_url}, mocap {rig.mocap_url} (RB {RB_TOP} top, RB {RB_TIP} tip)")
            info = None
            while info is None:
                f = link.frames.read_frame()
                if f is not None and f.type == "info":
                    info = f.fields
            fw = ".".join(map(str, info["firmware_version"]))
            print(f"firmware {fw}, protocol {info['protocol_version']}, {info['tick_hz']} Hz, "
                  f"weights hash {info['weights_hash']:#010x}, acquisition {info['acquisition_us']} us")
            link.commands.send("start_waveform", waveform="circular", pmax_mpsi=10_000, duration_ms=0,
                               period_ms=10_000)
            print(f"\ntrial: circular, p_max 10 psi, {seconds:g} s of device time\n")
            header = ("t s", "DAC psi (seg 2, 3, 4)", "pouch psi P1..P5", "theta_hat", "theta")
            print("  ".join(f"{h:>{w}}" for h, w in zip(header, (5, 22, 36, 9, 6), strict=True)))
            telemetry = []
            next_ping_us = next_print_us = 0
            while not telemetry or telemetry[-1].time_us < seconds * 1e6:
                f = link.frames.read_frame()
                if f is None or f.type != "telemetry":
                    continue
                telemetry.append(f)
                if f.time_us >= next_ping_us:
                    link.commands.send("ping")
                    next_ping_us = f.time_us + 200_000
                if f.time_us >= next_print_us:
                    next_print_us += 2_000_000
                    dac = ", ".join(f"{c / CODES_PER_PSI:5.2f}" for c in f.fields["dac_code"])
                    pouches = " ".join(f"{counts_to_psi(c):6.3f}" for c in f.fields["adc_counts"])
                    rec = records.get(f.time_us // 10_000 * 10_000)
                    theta = f"{bending_deg(rec):6.2f}" if rec else "     -"
                    theta_hat = f.fields["theta_mdeg"] / 1e3
                    print(f"{f.time_us / 1e6:5.1f}  {dac:>22}  {pouches:>36}  {theta_hat:9.3f}  {theta}")
            link.commands.send("stop")
            link.commands.send("get_stats")
            stats = None
            while stats is None:
                f = link.frames.read_frame()
                if f is not None and f.type == "stats":
                    stats = f.fields
            s = link.frames.stats
    finally:
        rig.close()
    wall = time.monotonic() - t0
    span = (telemetry[-1].time_us - telemetry[0].time_us) / 1e6
    print(f"\n{len(telemetry)} telemetry frames over {span:.2f} s ({(len(telemetry) - 1) / span:.1f} per second); "
          f"link: {s.error_count} bad frames, {s.seq_gaps} sequence gaps")
    print(f"firmware: {stats['ticks']} ticks, {stats['ticks_late']} late, {stats['ticks_overrun']} overruns, "
          f"{stats['ticks_missed']} missed, {stats['rx_crc_errors']} bad host frames, {stats['tx_dropped']} dropped")
    print(f"{seconds:g} s simulated in {wall:.1f} s of wall time ({seconds / wall:.1f}x real time)")
    print("theta_hat is the chip's estimate with the checked-in weights (firmware/include/readout_weights.h, trained "
          "on shared/fixtures/); theta is the twin's.")
    print("These numbers come from the lab's calibrated twin of the arm, not from the arm itself.")
    return 0 if s.error_count == 0 and stats["ticks_overrun"] == 0 else 1


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", choices=("native", "avr"), default="native")
    p.add_argument("--topology", choices=("sealed", "coupled"), default="sealed")
    p.add_argument("--p0", type=float, default=1.0, metavar="PSI")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    try:
        return run(a.backend, a.topology, a.p0, a.seconds, a.seed)
    except PneumaError as e:
        print(f"demo_trial: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
