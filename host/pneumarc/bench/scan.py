"""``host bench scan``: the I2C devices that answer the board's bus scan against the map in its info
frame (two ADS1115, three MCP4725, the optional charge MCP4725): :func:`expected_devices`,
:func:`classify`. The scan: ``bus_found`` in ``shared/wire_format.md``.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass

from pneumarc.bench.report import BenchReport, Check, Figure
from pneumarc.bench.session import EXIT_CODES, add_bench_arguments, run_check
from pneumarc.device import SCAN_FIRST, SCAN_LAST, Device, DeviceInfo

ADS1115_ADDRESSES = range(0x48, 0x4C)
"""ADS1115: its ADDR pin tied to GND, VDD, SDA or SCL (TI SBAS444D, "I2C Address Selection")."""
MCP4725_ADDRESSES = range(0x60, 0x68)
"""MCP4725: 1100 A2 A1 A0, A2 A1 set at the factory, A0 a pin (Microchip DS22039D, "Device Addressing")."""

HELP = f"""\
Asks the board to probe its I2C bus again (scan_bus: an address-only write to 0x{SCAN_FIRST:02X}..0x{SCAN_LAST:02X})
and compares what acknowledged with the map in its info frame: the ADS1115 of each pouch (from the
pouch map), the MCP4725 of each driven segment, and the optional charge MCP4725. One row per device:
  OK          it answered;
  MISSING     a mapped device did not answer (FAIL: its pouches or segment cannot work);
  absent      the optional charge regulator's DAC did not answer (not a failure: charge by hand);
  UNEXPECTED  an address the map does not use answered (reported, not a failure).
Why an unexpected device does not fail the scan: I2C addresses are distinct, so a chip at an address
the map does not use cannot disturb the mapped ones; and an address-only probe cannot tell which chip
answered, so a foreign chip at a mapped address shows as OK here (host bench zero and gain catch it
by its readings). An UNEXPECTED address in the ADS1115 (0x48-0x4B) or MCP4725 (0x60-0x67) range next
to a MISSING device of that kind says so: likely the same chip with its address pin strapped wrong."""


@dataclass(frozen=True)
class Expected:
    """A device the map names: its address, chip, and what it is for."""

    address: int
    chip: str
    role: str
    optional: bool = False


def expected_devices(info: DeviceInfo) -> list[Expected]:
    """The devices the info frame's map names: ADS1115 #0 and #1 (with the pouches each reads,
    from pouch_map), the MCP4725 of segments 2..4, the charge MCP4725 when one is configured."""
    f = info.fields
    out = []
    for index, address in enumerate(f["adc_address"]):
        pouches = [f"P{p + 1}" for p, entry in enumerate(f["pouch_map"]) if entry >> 4 == index]
        role = f"ADS1115 #{index}, pouches {', '.join(pouches)}" if pouches else f"ADS1115 #{index}, no pouch"
        out.append(Expected(address, "ADS1115", role))
    for segment, address in enumerate(f["dac_address"], start=2):
        out.append(Expected(address, "MCP4725", f"MCP4725, segment {segment} regulator"))
    if f["charge_dac_address"]:
        out.append(Expected(f["charge_dac_address"], "MCP4725", "MCP4725, charge regulator (optional)", optional=True))
    return out


def _family(address: int) -> str | None:
    if address in ADS1115_ADDRESSES:
        return "ADS1115"
    if address in MCP4725_ADDRESSES:
        return "MCP4725"
    return None


def classify(expected: list[Expected], found: list[int]) -> list[Check]:
    """One row per mapped device (OK / MISSING, a FAIL / absent when optional) and one per
    address that answered but is not mapped (UNEXPECTED, not a failure: see :data:`HELP`)."""
    answered = set(found)
    rows = []
    seen: dict[int, Expected] = {}
    missing_chips = {e.chip for e in expected if e.address not in answered and not e.optional}
    for e in expected:
        subject = f"0x{e.address:02X}"
        if e.address in seen:
            rows.append(Check(subject, e.role, "MAPPED TWICE", "", "FAIL", note=f"also {seen[e.address].role}"))
            continue
        seen[e.address] = e
        if e.address in answered:
            rows.append(Check(subject, e.role, "OK", "", "PASS"))
        elif e.optional:
            rows.append(Check(subject, e.role, "absent", "", "SKIP", note="optional: charge the column by hand"))
        else:
            rows.append(
                Check(subject, e.role, "MISSING", "", "FAIL", note="no acknowledge: wiring, power, address pin")
            )
    for address in sorted(answered - set(seen)):
        chip = _family(address)
        note = "not in the map"
        if chip is not None and chip in missing_chips:
            note += f"; in the {chip} range while a mapped {chip} is MISSING: its address pin?"
        rows.append(Check(f"0x{address:02X}", "unmapped device", "UNEXPECTED", "", "PASS", note=note))
    return rows


def measure(device: Device, args: argparse.Namespace) -> tuple[BenchReport, Figure | None]:
    device.stop_outputs(attempts=2)  # scan_bus runs only while the outputs are at zero
    device.request("scan_bus", "info")  # the answer is a fresh info frame: Device.info
    expected = expected_devices(device.info)
    found = device.info.bus_found()
    report = BenchReport("scan", classify(expected, found))
    report.data = {
        "found": [f"0x{a:02X}" for a in found],
        "expected": [{**asdict(e), "address": f"0x{e.address:02X}"} for e in expected],
        "probed": f"0x{SCAN_FIRST:02X}..0x{SCAN_LAST:02X}",
    }
    return report, None


def register(checks: argparse._SubParsersAction) -> None:
    p = checks.add_parser(
        "scan",
        help="the I2C devices that answer, against the map in the info frame",
        description=HELP,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.set_defaults(func=lambda args: run_check(args, measure))
