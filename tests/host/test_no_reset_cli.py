"""``--no-reset`` on the commands that open the board's port: its limits in ``--help``, and a
one-line error where it cannot work (a virtual rig's socket:// port has no DTR line).

``host``'s main() runs in this process (the subprocess would only add seconds of imports),
with an 80-column help as a pipe gets it."""

from __future__ import annotations

import pytest

from pneumarc.cli import main


@pytest.mark.parametrize(
    "argv",
    [
        ["info", "--no-reset", "--port", "socket://127.0.0.1:9"],
        ["monitor", "--no-reset", "--no-plot", "--duration", "1", "--port", "socket://127.0.0.1:9"],
        ["record", "--no-reset", "--duration", "30", "--out", "never_written", "--port", "socket://127.0.0.1:9"],
    ],
)
def test_no_reset_on_a_virtual_rigs_port_is_a_one_line_error(argv: list[str], capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "has no DTR line to hold" in err, err
    assert not list(tmp_path.iterdir()), "nothing was written"


@pytest.mark.parametrize("command", ["info", "monitor", "record"])
def test_help_states_the_limits_of_no_reset(command: str, capsys, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert e.value.code == 0 and "--no-reset" in text
    for limit in ("HUPCL", "first open after plugging it in", "Windows", "socket://"):
        assert limit in text, limit
