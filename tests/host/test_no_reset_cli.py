"""``--no-reset`` on the commands that open the board's port: its limits in ``--help``, and a
one-line error where it cannot work (a virtual rig's socket:// port has no DTR line)."""

from __future__ import annotations

import pytest

from flash_helpers import host


@pytest.mark.parametrize(
    "argv",
    [
        ["info", "--no-reset", "--port", "socket://127.0.0.1:9"],
        ["monitor", "--no-reset", "--no-plot", "--duration", "1", "--port", "socket://127.0.0.1:9"],
        ["record", "--no-reset", "--duration", "30", "--out", "never_written", "--port", "socket://127.0.0.1:9"],
    ],
)
def test_no_reset_on_a_virtual_rigs_port_is_a_one_line_error(argv: list[str]) -> None:
    done = host(*argv, timeout=60)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "has no DTR line to hold" in done.stderr, done.stderr


@pytest.mark.parametrize("command", ["info", "monitor", "record"])
def test_help_states_the_limits_of_no_reset(command: str) -> None:
    done = host(command, "--help", timeout=60)
    text = " ".join(done.stdout.split())
    assert done.returncode == 0 and "--no-reset" in text
    for limit in ("HUPCL", "first open after plugging it in", "Windows", "socket://"):
        assert limit in text, limit
