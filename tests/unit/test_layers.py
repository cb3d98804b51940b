"""Dependencies point one way: every import arrow between the packages is checked here (ast scan).

* the library (swarm/ without the operator's command, launcher and test kit) never imports agents/;
* agents/ never imports the operator's tools (those, swarm.cli_fleet and swarm.fleet);
* sim/ imports neither swarm nor agents, nor zenoh or pydantic.
Imports inside functions count as much as those at the top of a module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# The operator's side (the command, the launcher, the test kit): may reach into agents/ to run them.
OPERATOR = {"swarm.cli", "swarm.cli_record", "swarm.cli_run", "swarm.launch", "swarm.launch_processes", "swarm.testing"}
TOOLS = {*OPERATOR, "swarm.cli_fleet", "swarm.fleet"}


def imported(path: Path, package: str | None = None) -> set[str]:
    """Every module `path` imports (absolute names; relative imports resolved against its package)."""
    package = package or ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out |= {f"{base}.{alias.name}" for alias in node.names}  # `from swarm import fleet`
    return out


def modules(package: str) -> list[tuple[str, Path]]:
    return [(".".join(p.relative_to(ROOT).with_suffix("").parts), p) for p in sorted((ROOT / package).rglob("*.py"))]


def _under(name: str, roots: set[str]) -> bool:
    return any(name == r or name.startswith(r + ".") for r in roots)


def test_the_scan_sees_imports_inside_functions_and_relative_ones(tmp_path: Path) -> None:
    src = "from . import fleet\n\ndef f():\n    import agents.core\n    from swarm.cli import main\n"
    p = tmp_path / "probe.py"
    p.write_text(src)
    got = imported(p, package="swarm")
    assert {"swarm.fleet", "agents.core", "swarm.cli"} <= got


@pytest.mark.parametrize(("name", "path"), modules("swarm"), ids=lambda x: str(x) if isinstance(x, str) else "")
def test_the_library_never_imports_agents(name: str, path: Path) -> None:
    if _under(name, OPERATOR):
        return
    bad = {m for m in imported(path) if _under(m, {"agents"})}
    assert not bad, f"{name} imports {sorted(bad)}: only {sorted(OPERATOR)} may reach into agents/"


@pytest.mark.parametrize(("name", "path"), modules("agents"), ids=lambda x: str(x) if isinstance(x, str) else "")
def test_agents_never_import_the_operators_tools(name: str, path: Path) -> None:
    bad = {m for m in imported(path) if _under(m, TOOLS)}
    assert not bad, f"{name} imports {sorted(bad)}"


@pytest.mark.parametrize(("name", "path"), modules("sim"), ids=lambda x: str(x) if isinstance(x, str) else "")
def test_sim_imports_neither_swarm_nor_agents(name: str, path: Path) -> None:
    bad = {m for m in imported(path) if _under(m, {"swarm", "agents", "zenoh", "pydantic"})}
    assert not bad, f"{name} imports {sorted(bad)}"
