"""The layout of the Python tests: shared code lives in helper modules, never in a test module that
another one imports, and the tier marks of tests/host/conftest.py name tests that exist."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parents[1]
MODULES = sorted(p for folder in ("host", "sim", "simavr") for p in (TESTS / folder).glob("*.py"))


def imported_modules(path: Path) -> set[str]:
    """The top-level names of every module `path` imports, at any depth of its code."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_the_modules_are_found() -> None:
    names = {p.name for p in MODULES}
    assert {"conftest.py", "test_test_layout.py", "board_driver.py", "test_board.py"} <= names


@pytest.mark.parametrize("path", MODULES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_no_module_imports_a_test_module(path: Path) -> None:
    test_modules = {p.stem for p in MODULES if p.stem.startswith("test_")}
    wrong = sorted(imported_modules(path) & test_modules)
    assert not wrong, f"{path.name} imports the test module(s) {wrong}: move what they share to a helper module"


def test_the_check_sees_an_import_of_a_test_module(tmp_path: Path) -> None:
    module = tmp_path / "test_x.py"
    module.write_text("import os\nfrom test_sim_rig import free_udp_socket\n\ndef f():\n    import test_wire.sub\n")
    assert imported_modules(module) == {"os", "test_sim_rig", "test_wire"}


def test_the_tier_marks_name_tests_that_exist() -> None:
    """Every key of conftest.MARKS is `module` or `module::test` of a module and a test in tests/host."""
    tree = ast.parse((TESTS / "host" / "conftest.py").read_text())
    marks = next(
        node.value
        for node in tree.body
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "MARKS"
    )
    assert isinstance(marks, ast.Dict)
    keys = [ast.literal_eval(key) for key in marks.keys if key is not None]
    assert keys, "MARKS is empty: nothing to check"
    for key in keys:
        module, _, test = key.partition("::")
        path = TESTS / "host" / module
        assert path.is_file(), f"MARKS: no module {module}"
        if test:
            defined = {n.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.FunctionDef)}
            assert test in defined, f"MARKS: no test {test} in {module}"
