"""Every script of examples/ runs as its docstring says, against real agent processes over Zenoh on loopback.

plan_one_step.py is imported and its `main()` called; read_fleet.py, send_target.py and
raw_zenoh_client.py run as subprocesses (`python examples/X.py --fleet F --connect ENDPOINT`) against
a fleet from the package's `swarm_fleet` fixture, and the fleet's own client then checks what they
did; test_my_fleet.py runs under its own pytest. A new example without a test here fails the suite.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from swarm.testing import SwarmFleet
from swarm.wire.messages import StateMsg

pytestmark = [pytest.mark.integration]
REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
IDS = ["uav0", "uav1", "uav2"]
COVERED: dict[str, str] = {}  # example file name -> the test that runs it

F = TypeVar("F", bound=Callable[..., object])


def covers(name: str) -> Callable[[F], F]:
    """Register the decorated test as the one that runs examples/`name`."""

    def register(test: F) -> F:
        assert name not in COVERED, f"{name} has two tests"
        COVERED[name] = test.__name__
        return test

    return register


def run_example(name: str, fleet: SwarmFleet, *args: str, timeout_s: float = 30.0) -> str:
    """Run examples/`name` against `fleet` as a user would; its stdout, after checking it exited 0."""
    cmd = [sys.executable, str(EXAMPLES / name), "--fleet", fleet.fleet_name, "--connect", fleet.endpoints[0], *args]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, f"{name} exited {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr[-3000:]}"
    return r.stdout


def cmd_id_in(out: str) -> str:
    m = re.search(r"cmd_id (\S+)", out)
    assert m, out
    return m.group(1)


def assert_states_show_target(fleet: SwarmFleet, cmd_id: str, xy: tuple[float, float], radius_m: float) -> None:
    """Every agent's state (read by the fixture's own client) shows command `cmd_id`: target `xy`, `radius_m`."""

    def shown() -> dict[str, StateMsg] | None:
        st = fleet.states()
        return st if set(st) == set(IDS) and all(s.cmd_id == cmd_id for s in st.values()) else None

    for s in fleet.wait_until(shown, 10.0, f"every agent's state to show command {cmd_id}").values():
        assert s.target_m is not None and s.target_m[:2] == pytest.approx(xy, abs=1e-3), s
        assert s.radius_m == pytest.approx(radius_m, abs=1e-3), s


@covers("plan_one_step.py")
@pytest.mark.timeout(60)
def test_plan_one_step(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("example_plan_one_step", EXAMPLES / "plan_one_step.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main([]) == 0
    out = capsys.readouterr().out
    h = re.search(r"h\* = \(([-+.\d]+), ([-+.\d]+)\) m", out)
    assert h, out
    assert max(abs(float(h.group(1))), abs(float(h.group(2)))) <= 0.4 + 1e-9  # within the box h_max
    before, after = (float(v) for v in re.findall(r"cost L_i\(\S+\)\s+= ([-.\d]+)", out))
    assert after < before, out  # this scene has a better step than standing still
    assert module.main(["--seed", "1"]) == 0 and capsys.readouterr().out == out  # same seed, same h*


@covers("read_fleet.py")
@pytest.mark.timeout(90)
def test_read_fleet(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(3)
    out = run_example("read_fleet.py", fleet)
    assert f"3 members: {', '.join(IDS)}" in out, out
    for aid in IDS:
        line = next((ln for ln in out.splitlines() if ln.strip().startswith(f"{aid}:")), None)
        assert line is not None and "mode flying" in line and "goal none" in line, out
        assert "health " in line and "health -" not in line, out  # "ok", or what a busy host made late


@covers("send_target.py")
@pytest.mark.timeout(150)
def test_send_target(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(3)
    out = run_example(
        "send_target.py", fleet, "--x", "0.5", "--y", "0.5", "--radius", "1", "--timeout", "60", timeout_s=90.0
    )
    assert f"accepted: {', '.join(IDS)}" in out and "missing:  -" in out, out
    assert "arrived 3/3" in out, out
    assert_states_show_target(fleet, cmd_id_in(out), (0.5, 0.5), 1.0)
    fleet.wait_until(  # the fixture's client agrees (a snapshot could catch an agent still settling)
        lambda: {a for a, s in fleet.states().items() if s.goal_status == "arrived"} == set(IDS),
        30.0,
        "every agent's goal_status to be arrived",
    )


@covers("raw_zenoh_client.py")
@pytest.mark.timeout(90)
def test_raw_zenoh_client(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(3)
    out = run_example("raw_zenoh_client.py", fleet, "--x", "0.5", "--y", "-0.5", "--radius", "1")
    assert f"members: {', '.join(IDS)}" in out, out
    for aid in IDS:
        key = rf"swarm/{fleet.fleet_name}/state/-?\d+/-?\d+/{aid}"  # in its cell
        assert re.search(rf"{aid}: pos_m \(.*\)\s+mode flying\s+on {key}$", out, re.M), out
    assert f"accepted: {', '.join(IDS)}" in out and "missing:  -" in out, out
    assert_states_show_target(fleet, cmd_id_in(out), (0.5, -0.5), 1.0)


@covers("test_my_fleet.py")
@pytest.mark.timeout(180)
def test_my_fleet_under_its_own_pytest(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "PYTEST_ADDOPTS")}
    cmd = [sys.executable, "-m", "pytest", "-q", "examples/test_my_fleet.py", "-p", "no:cacheprovider"]
    cmd.append(f"--basetemp={tmp_path / 'basetemp'}")  # its fleets' logs stay in this test's tmp_path
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        out = proc.communicate(timeout=160.0)[0]
    except subprocess.TimeoutExpired:  # SIGTERM: its plugin stops the agents; then the whole group
        proc.send_signal(signal.SIGTERM)
        try:
            out = proc.communicate(timeout=15.0)[0]
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out = proc.communicate(timeout=15.0)[0]
        pytest.fail(f"examples/test_my_fleet.py took over 160 s:\n{out[-5000:]}")
    assert proc.returncode == 0, out[-5000:]
    assert re.search(r"\b1 passed\b", out), out[-5000:]


def _tree(name: str) -> ast.Module:
    return ast.parse((EXAMPLES / name).read_text(), filename=name)


@pytest.mark.timeout(10)
def test_every_example_has_a_test() -> None:
    examples = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert examples, "no examples found"
    untested = sorted(set(examples) - set(COVERED))
    assert not untested, f"examples without a test in {Path(__file__).name}: {untested} (add one with @covers)"
    assert sorted(COVERED) == examples, f"tests of examples that do not exist: {sorted(set(COVERED) - set(examples))}"


@pytest.mark.timeout(10)
@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_every_example_has_a_docstring_a_main_and_an_exit_code(name: str) -> None:
    tree = _tree(name)
    doc = ast.get_docstring(tree)
    assert doc and f"examples/{name}" in doc, f"{name}: its docstring must say what it shows and how to run it"
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert len(mains) == 1 and [a.arg for a in mains[0].args.args] == ["argv"], f"{name}: needs main(argv=None)"
    assert mains[0].args.defaults and isinstance(mains[0].args.defaults[0], ast.Constant), name
    guard = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    assert len(guard) == 1 and ast.unparse(guard[0].body[0]) == "sys.exit(main())", f"{name}: needs sys.exit(main())"
    assert 20 <= len((EXAMPLES / name).read_text().splitlines()) <= 80, f"{name}: keep an example short"


@pytest.mark.timeout(10)
def test_the_raw_client_imports_nothing_of_this_repository() -> None:
    imported: set[str] = set()
    for node in ast.walk(_tree("raw_zenoh_client.py")):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "a relative import"
            imported.add((node.module or "").split(".")[0])
        elif isinstance(node, ast.Call) and ast.unparse(node.func) in ("__import__", "importlib.import_module"):
            pytest.fail(f"a dynamic import: {ast.unparse(node)}")
    assert not imported & {"swarm", "agents", "sim", "tests"}, sorted(imported)
    assert {"zenoh", "msgpack"} <= imported, sorted(imported)
