"""The import contract (README, "What is here"): arrows point inwards, no cycles, small
modules and classes.

Every ``import`` in every module of ``smz_rover`` counts, wherever it is: at the top,
deferred inside a function, or under ``if TYPE_CHECKING:``. A name is resolved to the
module it comes from (``from smz_rover.sim import world`` is ``smz_rover.sim.world``;
``from smz_rover.sim.world import World`` is ``smz_rover.sim.world``).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = "smz_rover"
ROOT = Path(__file__).resolve().parent.parent / PACKAGE
MAX_LINES = 800
MAX_METHODS = 35

# Layer -> the layers it may import (besides itself). A layer is a subpackage or a
# top-level module of smz_rover; a layer not listed here is unconstrained (the outer
# shell: cli, clicommands, designtool, bench, scenario, the telemetry wiring).
# ``config`` (the validated service config) sits on ``core``; the scenario and world
# types embed its blocks (a scenario file overrides them), so ``world`` may use it.
ALLOWED: dict[str, frozenset[str]] = {
    "core": frozenset(),
    "mavlink": frozenset({"core"}),
    # The planner (map, search) is pure like core, on top of it; the config checks its
    # block, the service runs it off the tick. The simulator never plans.
    "planner": frozenset({"core"}),
    "config": frozenset({"core", "mavlink", "planner"}),
    "world": frozenset({"core", "config"}),
}
# Layer -> layers it must never import (the rest is allowed).
FORBIDDEN: dict[str, frozenset[str]] = {
    "sim": frozenset({"service", "scenario", "telemetry", "bench", "planner"}),
    "service": frozenset({"sim", "scenario", "telemetry", "bench"}),
    "telemetry": frozenset({"sim", "scenario"}),
}
# The package's own root (``smz_rover/__init__.py``: the version string) is no layer.
ROOT_LAYER = ""


@dataclass(frozen=True)
class Import:
    source: str  # importing module, dotted
    target: str  # imported module of the package, dotted
    line: int


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: Path) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def _resolve(node: ast.ImportFrom, source: str, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = source.split(".")
    drop = node.level - 1 if is_package else node.level
    base = base[: len(base) - drop] if drop else base
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(source: str, path: Path, known: Iterable[str]) -> Iterator[Import]:
    """Every import of a package module in ``path``, at any depth of the syntax tree."""
    known = set(known)
    package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == PACKAGE:
                    yield Import(source, _owner(alias.name, known), node.lineno)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node, source, package)
            if base.split(".")[0] != PACKAGE:
                continue
            for alias in node.names:
                full = f"{base}.{alias.name}"
                yield Import(source, full if full in known else _owner(base, known), node.lineno)


def _owner(name: str, known: set[str]) -> str:
    """The longest known module that ``name`` is or lies in."""
    parts = name.split(".")
    while parts and ".".join(parts) not in known:
        parts.pop()
    return ".".join(parts) or name


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ROOT_LAYER


def layer_violations(edges: Iterable[Import], where: dict[str, Path], root: Path) -> list[str]:
    out = []
    for e in edges:
        src, dst = layer(e.source), layer(e.target)
        if src == dst or dst == ROOT_LAYER:
            continue
        bad = (src in ALLOWED and dst not in ALLOWED[src]) or dst in FORBIDDEN.get(src, ())
        if bad:
            rel = where[e.source].relative_to(root.parent)
            out.append(f"outward import: {rel}:{e.line} {e.source} -> {e.target}")
    return list(dict.fromkeys(out))


def cycles(edges: Iterable[Import]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        if e.source != e.target:
            graph.setdefault(e.source, set()).add(e.target)
            graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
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
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def size_violations(where: dict[str, Path], root: Path) -> list[str]:
    out = []
    for name, path in where.items():
        rel = path.relative_to(root.parent)
        text = path.read_text()
        lines = len(text.splitlines())
        if lines > MAX_LINES:
            out.append(f"module too long: {rel} has {lines} lines (max {MAX_LINES})")
        for node in ast.walk(ast.parse(text, str(path))):
            if isinstance(node, ast.ClassDef):
                n = sum(
                    isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef) for item in node.body
                )
                if n > MAX_METHODS:
                    out.append(
                        f"class too big: {rel}:{node.lineno} {name}.{node.name} has {n} "
                        f"methods (max {MAX_METHODS})"
                    )
    return out


def violations(root: Path = ROOT) -> list[str]:
    where = modules(root)
    edges = [e for name, path in where.items() for e in imports_of(name, path, where)]
    out = layer_violations(edges, where, root)
    out += [f"import cycle: {' <-> '.join(c)}" for c in cycles(edges)]
    out += size_violations(where, root)
    return out


def test_the_package_keeps_its_import_contract() -> None:
    found = violations()
    assert not found, f"{len(found)} violation(s) of the import contract:\n" + "\n".join(found)


# -- the checker itself, on planted trees -------------------------------------------------


def _tree(tmp: Path, files: dict[str, str]) -> Path:
    root = tmp / PACKAGE
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for d in [root, *[p for p in root.rglob("*") if p.is_dir()]]:
        (d / "__init__.py").touch()
    return root


def test_a_clean_tree_has_no_violation(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "core/a.py": "import math\n",
            "mavlink/m.py": "from smz_rover.core.a import math\n",
            "sim/s.py": "from smz_rover.core import a\nfrom smz_rover.world import w\n",
            "world/w.py": "from smz_rover.core.a import x\n",
            "scenario/r.py": "from smz_rover.sim.s import S\nfrom smz_rover.service import d\n",
            "service/d.py": "from . import e\n",
            "service/e.py": "from ..core import a\n",
        },
    )
    assert violations(root) == []


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        # a deferred import, a TYPE_CHECKING one and a relative one all count
        (
            {"core/a.py": "def f():\n    from smz_rover.config import X\n", "config.py": ""},
            "outward import: smz_rover/core/a.py:2 smz_rover.core.a -> smz_rover.config",
        ),
        (
            {
                "sim/s.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                "    from smz_rover.scenario.r import R\n",
                "scenario/r.py": "",
            },
            "outward import: smz_rover/sim/s.py:3 smz_rover.sim.s -> smz_rover.scenario.r",
        ),
        (
            {"service/d.py": "from ..sim import s\n", "sim/s.py": ""},
            "outward import: smz_rover/service/d.py:1 smz_rover.service.d -> smz_rover.sim.s",
        ),
        (
            {"world/w.py": "import smz_rover.sim.s\n", "sim/s.py": ""},
            "outward import: smz_rover/world/w.py:1 smz_rover.world.w -> smz_rover.sim.s",
        ),
        (
            {"mavlink/m.py": "from smz_rover import config\n", "config.py": ""},
            "outward import: smz_rover/mavlink/m.py:1 smz_rover.mavlink.m -> smz_rover.config",
        ),
        (
            {"telemetry/t.py": "from smz_rover.sim.s import S\n", "sim/s.py": ""},
            "outward import: smz_rover/telemetry/t.py:1 smz_rover.telemetry.t -> smz_rover.sim.s",
        ),
        (
            {
                "scenario/a.py": "from smz_rover.scenario.b import B\n",
                "scenario/b.py": "def f():\n    from smz_rover.scenario import c\n",
                "scenario/c.py": "from smz_rover.scenario.a import A\n",
            },
            "import cycle: smz_rover.scenario.a <-> smz_rover.scenario.b <-> smz_rover.scenario.c",
        ),
        (
            {"sim/big.py": "x = 1\n" * (MAX_LINES + 1)},
            f"module too long: smz_rover/sim/big.py has {MAX_LINES + 1} lines (max {MAX_LINES})",
        ),
        (
            {
                "sim/k.py": "class K:\n"
                + "".join(f"    def m{i}(self): pass\n" for i in range(MAX_METHODS + 1))
            },
            f"class too big: smz_rover/sim/k.py:1 smz_rover.sim.k.K has {MAX_METHODS + 1} "
            f"methods (max {MAX_METHODS})",
        ),
    ],
)
def test_a_planted_violation_is_found(tmp_path: Path, files: dict[str, str], expected: str) -> None:
    assert violations(_tree(tmp_path, files)) == [expected]


def test_a_class_at_the_limit_passes(tmp_path: Path) -> None:
    body = "".join(f"    async def m{i}(self): pass\n" for i in range(MAX_METHODS))
    assert violations(_tree(tmp_path, {"sim/k.py": "class K:\n" + body})) == []
