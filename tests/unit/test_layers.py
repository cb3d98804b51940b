"""Folders are layers: every module belongs to one part, and a part imports only the parts below it.

`PARTS` is the one table (docs/design.md shows it): a part is a set of module prefixes, and what it
may import of the project. The checks scan every module's imports with `ast`, imports inside
functions included and `if TYPE_CHECKING:` blocks excluded (types only, never run). Also: no import
cycle between modules, nothing of the project imports an old module path (swarm/_moved.py), and
every old path still imports as the module it moved to.
"""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

from swarm._moved import MOVED

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("swarm", "agents", "sim")

# part -> (its module prefixes, the parts it may import). Read bottom-up: each row builds on rows above it.
PARTS: dict[str, tuple[set[str], set[str]]] = {
    "kernels": ({"swarm.kernels"}, set()),
    "vehicle": ({"sim"}, {"kernels"}),
    "stand-in": ({"sim.mavlink"}, {"vehicle"}),
    "wire": ({"swarm.wire"}, set()),
    "planner": ({"swarm.pso"}, {"kernels"}),
    "world": ({"swarm.world"}, {"kernels", "wire", "planner"}),
    "bus": ({"swarm.bus"}, {"wire"}),
    "security": ({"swarm.security"}, {"wire", "bus"}),
    "scenario": ({"swarm.scenario"}, {"wire", "planner", "world"}),
    "scoring": ({"swarm.scoring"}, {"kernels", "wire", "planner", "world", "scenario"}),
    "recording": ({"swarm.recording"}, {"wire", "planner", "world", "bus", "security", "scenario", "scoring"}),
    "agent": (
        {"agents"},
        {"kernels", "vehicle", "wire", "planner", "world", "bus", "security", "scenario", "scoring", "old paths"},
    ),
    "client": ({"swarm.client"}, {"wire", "bus", "security"}),
    "run": (
        {"swarm.run"},
        {"vehicle", "wire", "planner", "world", "bus", "security", "scenario", "scoring", "recording", "agent"}
        | {"client"},
    ),
    "test kit": (
        {"swarm.testing"},
        {"wire", "planner", "world", "bus", "security", "scenario", "scoring", "agent", "client", "run"},
    ),
    "command line": (
        {"swarm.cli"},
        {"wire", "planner", "world", "bus", "security", "scenario", "scoring", "recording", "agent", "client", "run"}
        | {"stand-in", "front"},
    ),
    # the package's face: its public names (imported lazily), and the table of old module paths
    "old paths": ({"swarm._moved"}, set()),
    "front": ({"swarm"}, {"planner", "client", "old paths"}),
}


def part_of(module: str) -> str | None:
    """The part `module` belongs to: the one with the longest prefix that covers it."""
    best: tuple[int, str | None] = (-1, None)
    for name, (prefixes, _) in PARTS.items():
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best[0]:
                best = (len(p), name)
    if best[1] == "front" and module != "swarm":
        return None  # a module directly under swarm/ that is not the front: it belongs to no part
    return best[1]


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def imported(path: Path, package: str | None = None) -> set[str]:
    """Every module `path` imports when it runs (absolute names; relative imports resolved against its package)."""
    package = package or ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)  # `from swarm import fleet`
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return out


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_modules() -> list[tuple[str, Path]]:
    return [(module_name(p), p) for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def project_imports(path: Path) -> set[str]:
    """The project's modules `path` imports (a `from x import name` counts as x, and as x.name if that is a module)."""
    known = {m for m, _ in all_modules()}
    out = set()
    for m in imported(path):
        if m.split(".")[0] not in PACKAGES:
            continue
        if m in known or m in MOVED:
            out.add(m)
        elif m.rsplit(".", 1)[0] in known:
            out.add(m.rsplit(".", 1)[0])
    return out


def test_the_scan_sees_imports_inside_functions_and_relative_ones_but_not_type_checking(tmp_path: Path) -> None:
    src = (
        "from typing import TYPE_CHECKING\nfrom . import fleet\n\nif TYPE_CHECKING:\n    import agents.lockstep\n\n"
        "def f():\n    import agents.core\n    from swarm.cli import main\n"
    )
    p = tmp_path / "probe.py"
    p.write_text(src)
    got = imported(p, package="swarm")
    assert {"swarm.fleet", "agents.core", "swarm.cli"} <= got
    assert "agents.lockstep" not in got


def test_the_design_document_shows_this_table() -> None:
    """docs/design.md's table of layers says what PARTS says: each part's folder and what it may import."""
    text = (ROOT / "docs" / "design.md").read_text()
    rows = {}
    for line in text.split("## Layers", 1)[1].split("\n## ", 1)[0].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] in PARTS:
            rows[cells[0]] = {x.strip() for x in cells[3].split(",") if x.strip() not in ("", "-")}
    assert set(rows) == set(PARTS), f"parts in docs/design.md {sorted(rows)} vs the test's {sorted(PARTS)}"
    for name, (_, may) in PARTS.items():
        assert rows[name] == may, f"{name}: docs/design.md says {sorted(rows[name])}, the test {sorted(may)}"


def test_every_module_belongs_to_a_part() -> None:
    orphans = [m for m, _ in all_modules() if part_of(m) is None]
    assert not orphans, f"modules in no part of the layer table (docs/design.md): {orphans}"


@pytest.mark.parametrize(("name", "path"), all_modules(), ids=lambda x: x if isinstance(x, str) else "")
def test_a_part_imports_only_the_parts_below_it(name: str, path: Path) -> None:
    mine = part_of(name)
    assert mine is not None
    allowed = PARTS[mine][1] | {mine}
    bad = {m for m in project_imports(path) if m not in MOVED and part_of(m) not in allowed}
    assert not bad, f"{name} ({mine}) imports {sorted(bad)}: {mine} may import only {sorted(allowed)}"


@pytest.mark.parametrize(("name", "path"), all_modules(), ids=lambda x: x if isinstance(x, str) else "")
def test_nothing_of_the_project_imports_an_old_module_path(name: str, path: Path) -> None:
    old = sorted(m for m in project_imports(path) if m in MOVED)
    assert not old, f"{name} imports the old paths {old}: import {[MOVED[m] for m in old]}"


def test_the_vehicle_imports_neither_zenoh_nor_pydantic() -> None:
    for name, path in all_modules():
        if part_of(name) == "vehicle":
            bad = {m for m in imported(path) if m.split(".")[0] in ("zenoh", "pydantic")}
            assert not bad, f"{name} imports {sorted(bad)}"


def test_no_import_cycle_between_modules() -> None:
    graph = {name: {m for m in project_imports(path) if m != name} for name, path in all_modules()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles: list[list[str]] = []

    def walk(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            nxt = MOVED.get(nxt, nxt)
            if nxt.startswith(node + ".") or node.startswith(nxt + "."):
                continue  # a package and its own modules: its __init__ re-exports them
            if state.get(nxt) == 1:
                cycles.append([*trail[trail.index(nxt) :], nxt] if nxt in trail else [node, nxt])
            elif state.get(nxt) is None:
                walk(nxt, [*trail, nxt])
        state[node] = 2

    for name in sorted(graph):
        if state.get(name) is None:
            walk(name, [name])
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize(("old", "new"), sorted(MOVED.items()))
def test_every_old_module_path_imports_as_the_module_it_moved_to(old: str, new: str) -> None:
    sys.modules.pop(old, None)  # imported before in this process: it would not be looked up again
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(old)
    assert mod is importlib.import_module(new)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)
