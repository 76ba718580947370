"""A line-rate ping flood on the virtual rig with the twin, read through the host's own link.

The host sends back-to-back pings for 2 s of device time, as fast as 115200 baud 8N1 carries
11-byte frames (1,047 a second; an ack is 18 bytes, so they cannot all be answered), then a
get_stats. Telemetry must keep >= 99 % of its 100 Hz frames, the host's reader must see no seq gap
(a dropped reply takes no seq number) and the acks that came plus stats.replies_dropped must be the
pings. tests/sim/test_link_flood.py does the same on the bare boards with an independent decoder.
"""

from __future__ import annotations

import pytest

from pneumarc.errors import PneumaError
from pneumarc.sim.board import board_command
from sim_helpers import Command, run_trial

PING_BYTES = 11  # 7-byte header + 2-byte CRC + 1 COBS byte + the delimiter (shared/wire_format.json)
BYTE_US = 10 / 115200 * 1e6
FLOOD_FROM_S, FLOOD_TO_S = 0.5, 2.5


def flood_commands() -> list[Command]:
    step = PING_BYTES * BYTE_US
    n = int((FLOOD_TO_S - FLOOD_FROM_S) * 1e6 / step)
    pings = [Command(round(FLOOD_FROM_S * 1e6 + k * step), "ping") for k in range(n)]
    return [*pings, Command(round((FLOOD_TO_S + 0.5) * 1e6), "get_stats")]


@pytest.mark.parametrize("backend", ["native", "avr"])
def test_telemetry_holds_under_a_line_rate_ping_flood_on_the_rig(backend: str) -> None:
    try:
        command = board_command(backend)
    except PneumaError as e:
        pytest.skip(f"the {backend} board cannot be built here: {e}")
    commands = flood_commands()
    t = run_trial(command, backend, commands, limit_s=120.0)
    pings = len(commands) - 1
    sent_from = min(f.time_us for f in t.sent if f.type == "ping")
    sent_to = max(f.time_us for f in t.sent if f.type == "ping")
    tel = [f for f in t.telemetry if sent_from <= f.time_us <= sent_to]
    assert tel, "no telemetry during the flood"
    span = (tel[-1].time_us - tel[0].time_us) // 10_000 + 1
    stats = [f for f in t.frames if f.type == "stats" and f.fields["rx_frames"] == pings + 1][-1].fields
    acks = [f for f in t.frames if f.type == "ack" and f.fields["cmd_type"] == 129]
    print(
        f"{backend}: {len(tel)} of {span} telemetry frames during {pings} pings; {len(acks)} acks, "
        f"replies_dropped {stats['replies_dropped']}, host seq gaps {t.link.seq_gaps}"
    )
    assert span >= 190
    assert len(tel) >= 0.99 * span
    assert t.link.seq_gaps == 0 and t.link.error_count == 0
    assert stats["tx_dropped"] == 0 and stats["replies_dropped"] > 0
    assert len(acks) + stats["replies_dropped"] == pings
