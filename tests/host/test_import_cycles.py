"""No import cycle in the ``pneumarc`` package, read statically from its sources with ``ast``.

Every ``import`` and ``from ... import`` counts, at module level or inside a function (a cycle
hidden behind an import in a function is still a cycle), except those under
``if TYPE_CHECKING:``, which never run. An import of ``pneumarc.a.b`` also runs the package
``pneumarc.a``; that edge counts unless the package encloses the importing module (it is
initialised first anyway). ``from pneumarc.a import b`` names the submodule when ``b`` is one.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGE_DIR = REPO / "host" / "pneumarc"


@dataclass(frozen=True)
class Edge:
    """``importer`` imports ``target`` at ``line``; ``local`` when the import is inside a function."""

    importer: str
    target: str
    line: int
    local: bool


def module_names(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` file under ``package_dir``."""
    root = package_dir.parent
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module) -> Iterable[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement that can run, with whether it is inside a function."""

    def visit(node: ast.AST, local: bool) -> Iterable[tuple[ast.Import | ast.ImportFrom, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for other in child.orelse:
                    yield from visit_one(other, local)
                continue
            yield from visit_one(child, local)

    def visit_one(node: ast.AST, local: bool) -> Iterable[tuple[ast.Import | ast.ImportFrom, bool]]:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, local
        inner = local or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        yield from visit(node, inner)

    yield from visit(tree, False)


def import_graph(package_dir: Path) -> list[Edge]:
    """The import edges between the modules of the package at ``package_dir`` (module docstring)."""
    modules = module_names(package_dir)
    edges = []
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        here = name if is_package else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node, local in _imports(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:
                    base_parts = here.split(".")
                    if node.level > 1:
                        base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [base] + [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
            for target in targets:
                parts = target.split(".")
                # the module and every package it is in: importing a.b.c runs a and a.b first
                for k in range(1, len(parts) + 1):
                    t = ".".join(parts[:k])
                    if t not in modules or t == name or name.startswith(t + "."):
                        continue
                    edges.append(Edge(name, t, node.lineno, local))
    return edges


def _adjacency(graph: Mapping[str, Iterable[str]]) -> dict[str, list[str]]:
    adj = {n: sorted(set(vs)) for n, vs in graph.items()}
    for vs in list(adj.values()):
        for v in vs:
            adj.setdefault(v, [])
    return adj


def tangles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components that hold a cycle (Tarjan), each sorted; sorted."""
    adj = _adjacency(graph)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def strongconnect(v: str) -> None:  # recursive: the package is far shallower than the recursion limit
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in adj[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            components.append(sorted(comp))

    for v in sorted(adj):
        if v not in index:
            strongconnect(v)
    return sorted(c for c in components if len(c) > 1 or c[0] in adj[c[0]])


def find_cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """One cycle per tangle (:func:`tangles`), as [a, b, ..., a]: the shortest through the
    tangle's first node; sorted."""
    adj = _adjacency(graph)
    cycles = []
    for comp in tangles(adj):
        members = set(comp)
        start = comp[0]
        parent: dict[str, str] = {}
        frontier = [start]
        last = None  # the node whose edge closes the cycle back to start
        while frontier and last is None:
            nxt = []
            for v in frontier:
                if start in adj[v]:
                    last = v
                    break
                for w in adj[v]:
                    if w in members and w not in parent and w != start:
                        parent[w] = v
                        nxt.append(w)
            frontier = nxt
        assert last is not None, comp  # a strongly connected component always closes
        path = [last]
        while path[-1] != start:
            path.append(parent[path[-1]])
        cycles.append([*reversed(path), start])
    return sorted(cycles)


def describe(cycle: list[str], edges: Iterable[Edge]) -> str:
    """``a (line 3) -> b (line 9, in a function) -> a``: where each step's import is."""
    first: dict[tuple[str, str], Edge] = {}
    for e in edges:
        first.setdefault((e.importer, e.target), e)
    out = cycle[0]
    for a, b in zip(cycle, cycle[1:], strict=False):
        e = first[(a, b)]
        out += f" (line {e.line}{', in a function' if e.local else ''}) -> {b}"
    return out


def package_cycles(package_dir: Path) -> list[str]:
    edges = import_graph(package_dir)
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.target)
    out = []
    for cycle, comp in zip(find_cycles(graph), tangles(graph), strict=True):
        more = f"; modules in the same tangle: {', '.join(comp)}" if len(comp) > len(cycle) - 1 else ""
        out.append(describe(cycle, edges) + more)
    return out


# --- the finder itself ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("graph", "want"),
    [
        ({"a": ["b"], "b": ["a"]}, [["a", "b", "a"]]),
        ({"a": ["b"], "b": []}, []),
        ({"a": ["a"]}, [["a", "a"]]),
        ({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}, [["a", "b", "c", "a"]]),
        ({"a": ["b", "c"], "b": ["c"], "c": []}, []),  # a diamond is no cycle
        ({"a": ["b"], "b": ["a"], "c": ["d"], "d": ["c"]}, [["a", "b", "a"], ["c", "d", "c"]]),
        ({"a": ["b", "x"], "b": ["c"], "c": ["a"], "x": ["a"]}, [["a", "x", "a"]]),  # the shortest through a
    ],
)
def test_the_cycle_finder_on_graphs_drawn_by_hand(graph: dict[str, list[str]], want: list[list[str]]) -> None:
    assert find_cycles(graph) == want


def write_package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / "pkg" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    return root / "pkg"


def test_an_import_inside_a_function_closes_a_cycle(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "def f():\n    from pkg import b\n    return b\n",
            "b.py": "from . import a\n",
        },
    )
    assert package_cycles(pkg) == ["pkg.a (line 2, in a function) -> pkg.b (line 1) -> pkg.a"]


def test_type_checking_imports_do_not_count_and_relative_imports_resolve(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "__init__.py": "",
            "sub/__init__.py": "from .x import X\n",
            "sub/x.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..y import Y\nX = 1\n",
            "y.py": "from .sub import x\nY = 2\n",
        },
    )
    edges = {(e.importer, e.target) for e in import_graph(pkg)}
    assert edges == {("pkg.sub", "pkg.sub.x"), ("pkg.y", "pkg.sub"), ("pkg.y", "pkg.sub.x")}
    assert package_cycles(pkg) == []


def test_importing_a_submodule_runs_its_package(tmp_path: Path) -> None:
    pkg = write_package(
        tmp_path,
        {
            "__init__.py": "",
            "study/__init__.py": "from pkg.study.report import R\n",
            "study/report.py": "import pkg.train.fit\nR = 1\n",
            "study/metrics.py": "M = 1\n",
            "train/__init__.py": "",
            "train/fit.py": "from pkg.study.metrics import M\n",
        },
    )
    assert package_cycles(pkg) == [
        "pkg.study (line 1) -> pkg.study.report (line 1) -> pkg.train.fit (line 1) -> pkg.study"
    ]


# --- the package ------------------------------------------------------------------------------
def test_the_package_has_no_import_cycle() -> None:
    assert len(module_names(PACKAGE_DIR)) > 30  # the package was found
    cycles = package_cycles(PACKAGE_DIR)
    assert not cycles, "import cycles in pneumarc:\n" + "\n".join(cycles)
