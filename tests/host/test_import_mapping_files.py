"""A mapping file that is not UTF-8 TOML is a one-line error naming it, and nothing is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from pneumarc.cli import main

LOG = "time,a1,a2,a3,a4,a5\n0.00,1,2,3,4,5\n0.01,1.1,2.1,3.1,4.1,5.1\n"

CASES = [
    # (case, the mapping file's bytes, or None for a folder; what the one line says)
    ("latin-1 text", 'name = "caf\xe9"\n'.encode("latin-1"), "not a mapping file (not UTF-8 TOML: byte 11 is 0xe9)"),
    ("binary", b"\xff\xfe\x00\x01\x02", "not a mapping file (not UTF-8 TOML: byte 0 is 0xff)"),
    ("torn TOML", b"name = [\n", "not valid TOML"),
    ("JSON, not TOML", b'{"name": "x"}', "not valid TOML"),
    ("a folder", None, "is a folder: give a TOML file"),
    ("empty", b"", "mapping"),
]


@pytest.mark.parametrize(("case", "content", "says"), CASES, ids=[c[0] for c in CASES])
def test_a_bad_mapping_file_is_one_line(case, content, says, tmp_path: Path, capsys) -> None:
    (tmp_path / "log.csv").write_text(LOG)
    mapping = tmp_path / "m.toml"
    if content is None:
        mapping.mkdir()
    else:
        mapping.write_bytes(content)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(SystemExit) as e:
        raise SystemExit(
            main(["import", str(tmp_path / "log.csv"), "--mapping", str(mapping), "--out", str(tmp_path / "t")])
        )
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2, err
    assert len(err.splitlines()) == 1 and says in err and "m.toml" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
