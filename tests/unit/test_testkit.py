"""The test kit's parts that need no fleet: the plugin's import cost, waits, start positions, agent
config files, process-group stopping, and `swarm_sim` (used here through the plugin's own fixture)."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import pytest

from agents.config import load_agent_config
from swarm.run.process_groups import spawn_group, stop_groups
from swarm.scenario import load_scenario, shipped_scenario
from swarm.testing import SimResult, SwarmFleet, WaitTimeout, safe_spread, wait_until
from swarm.testing.agent import config_toml

ROOT = Path(__file__).resolve().parents[2]
HOP = {
    "name": "hop",
    "duration_s": 8.0,
    "seed": 3,
    "params": {"dd_ip_m": 1.0},
    "agents": {"placement": "grid", "count": 3, "spacing_m": 2.0},
    "events": [{"t_s": 1.0, "kind": "target", "x_m": 0.0, "y_m": 0.0, "radius_m": 1.0}],
}


def test_loading_the_plugin_imports_neither_zenoh_nor_numpy_nor_agents() -> None:
    """pytest11 plugins load in every pytest run of the environment: ours must cost nothing."""
    code = (
        "import sys, pytest; before = set(sys.modules); import swarm.testing.plugin; "
        "print(sorted(set(sys.modules) - before))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    loaded = json.loads(out.stdout.replace("'", '"'))
    heavy = [m for m in loaded if m.split(".")[0] in ("zenoh", "numpy", "numba", "pydantic", "msgpack", "agents")]
    assert heavy == [], heavy
    assert set(loaded) <= {"swarm", "swarm._moved", "swarm.testing", "swarm.testing.plugin", "atexit"}, loaded


def test_the_entry_point_names_the_plugin_module() -> None:
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["pytest11"]
    assert eps == {"swarm": "swarm.testing.plugin"}
    import swarm.testing.plugin as plugin

    assert callable(plugin.swarm_fleet) and callable(plugin.swarm_sim)


def test_wait_until_returns_the_first_truthy_answer() -> None:
    answers = iter([None, 0, {}, {"uav0": 1}, "later"])
    assert wait_until(lambda: next(answers), 10.0, "a dict") == {"uav0": 1}


def test_wait_until_names_what_it_waited_for_and_what_it_saw() -> None:
    calls = []
    with pytest.raises(WaitTimeout, match=r"(?s)waiting for uav1 to land.*uav1: flying") as exc:
        wait_until(lambda: calls.append(1), 0.0, "uav1 to land", describe=lambda: "uav1: flying")
    assert isinstance(exc.value, AssertionError)  # pytest reports a failure, not an internal error
    assert len(calls) >= 1  # asked at least once, even with no time at all


def test_a_failing_description_does_not_hide_the_timeout() -> None:
    def broken() -> str:
        raise RuntimeError("session closed")

    with pytest.raises(WaitTimeout, match=r"(?s)waiting for x.*could not describe.*session closed"):
        wait_until(lambda: False, 0.0, "x", describe=broken)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 10, 17])
def test_safe_spread_is_centred_and_far_enough_apart(n: int) -> None:
    pts = safe_spread(n)
    assert len(pts) == n == len(set(pts))
    if n > 1:
        assert min(math.dist(p, q) for p, q in itertools.combinations(pts, 2)) >= 2.0 - 1e-9
    side = math.ceil(math.sqrt(n))
    xs = {x for x, _ in pts}
    assert len(xs) == min(n, side) and math.isclose(min(xs), -max(xs))


def test_an_agent_config_dict_becomes_a_toml_file_the_agent_reads(tmp_path: Path) -> None:
    cfg = {"control_rate_hz": 100.0, "state_filter": "all", "align_ticks": True, "params": {"dd_ij_m": 1.5}}
    path = tmp_path / "agent.toml"
    path.write_text(config_toml(cfg))
    assert tomllib.loads(path.read_text()) == cfg
    agent = load_agent_config(path, id="uav0", fleet="t-x")
    assert agent.control_rate_hz == 100.0 and agent.params.dd_ij_m == 1.5 and agent.state_filter == "all"
    with pytest.raises(TypeError, match="list"):
        config_toml({"bad": [1, 2]})


_IGNORES_TERM = (
    "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
)


@pytest.mark.timeout(60)
def test_stop_groups_terminates_and_kills_what_ignores_sigterm(tmp_path: Path) -> None:
    polite = spawn_group([sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(60)"], None)
    log = tmp_path / "stubborn.log"
    stubborn = spawn_group([sys.executable, "-c", _IGNORES_TERM], log)
    try:
        wait_until(lambda: "ready" in log.read_text(), 30.0, "the stubborn child to ignore SIGTERM")
        killed = stop_groups([polite, stubborn], 0.5, signal.SIGTERM)
        assert polite.returncode == -signal.SIGTERM and stubborn.returncode == -signal.SIGKILL
        assert killed == [stubborn.pid]
        assert stop_groups([polite, stubborn], 0.5) == []  # already gone: nothing to do
    finally:
        for p in (polite, stubborn):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_a_fleet_without_agents_says_so(tmp_path: Path) -> None:
    fl = SwarmFleet(tmp_path)
    assert fl.fleet_name.startswith("t-") and fl.ids == [] and fl.endpoints == []
    with pytest.raises(RuntimeError, match="no agent or router started"):
        _ = fl.client
    with pytest.raises(KeyError, match="no agent 'uav0'"):
        fl.agent("uav0")
    assert "no client" in fl.describe()
    fl.close()
    fl.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        fl.start("uav0", wait=False)
    assert SwarmFleet(tmp_path).fleet_name != fl.fleet_name


def test_wait_state_asks_again_when_the_agent_did_not_answer(tmp_path: Path) -> None:
    """A poll the agent does not answer in time (a loaded host) is not an error, as a state that does
    not hold yet is not: both are asked again, and the first state that holds is returned."""
    fl = SwarmFleet(tmp_path)
    landed = SimpleNamespace(mode="landed")
    answers = iter([{}, {"uav1": landed}, {"uav0": SimpleNamespace(mode="flying")}, {}, {"uav0": landed}])
    fl.states = lambda timeout_s=0.5: next(answers)  # type: ignore[method-assign]
    assert fl.wait_state("uav0", lambda s: s.mode == "landed", 5.0, "uav0 landed") is landed
    fl.states = lambda timeout_s=0.5: {"uav1": landed}  # type: ignore[method-assign]
    with pytest.raises(WaitTimeout, match="uav0's state to hold"):
        fl.wait_state("uav0", lambda s: True, 0.2)
    fl.close()


def test_swarm_sim_flies_a_scenario_given_as_a_dict(swarm_sim: Callable[..., SimResult]) -> None:
    run = swarm_sim(HOP)
    assert run.scenario.name == "hop" and run.seed == 3 and run.out is None
    (phase,) = run.metrics["phases"]
    assert phase["target_error_m"] < 0.1 and phase["formation_error_m"] < 0.1
    assert run.metrics["safety_violations"] == 0
    assert sorted(run.recording.pos) == ["uav0", "uav1", "uav2"]


def test_swarm_sim_is_swarm_sim(swarm_sim: Callable[..., SimResult], tmp_path: Path) -> None:
    """The same metrics as `swarm sim --json` for a file, with --agents and --seed applied."""
    path = tmp_path / "hop.toml"
    path.write_text(_scenario_toml(HOP))
    run = swarm_sim(path, seed=5, agents=4, write=True)
    assert run.scenario.model_dump() == load_scenario(path).with_agents(4).model_dump() and run.seed == 5
    cli = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sim", str(path), "--json", "--seed", "5", "--agents", "4"]
        + ["--out", str(tmp_path / "cli")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cli.returncode == 0, cli.stderr
    want = json.loads(cli.stdout)
    assert {k: v for k, v in run.metrics.items() if k != "plan_time_us"} == {
        k: v for k, v in want.items() if k != "plan_time_us"
    }
    assert run.out is not None and (run.out / "metrics.json").read_text() == (tmp_path / "cli/metrics.json").read_text()
    assert (run.out / "hop.png").stat().st_size > 10_000


def test_swarm_sim_takes_a_scenario_object_and_names_bad_fields(swarm_sim: Callable[..., SimResult]) -> None:
    scn = load_scenario(shipped_scenario("paper-4.3"))
    assert swarm_sim(scn).scenario is scn
    with pytest.raises(ValueError, match=r"duration_s"):
        swarm_sim({**HOP, "duration_s": -1.0})
    with pytest.raises(ValueError, match="no such scenario file"):
        swarm_sim(Path("no-such-scenario.toml"))


def _scenario_toml(d: dict) -> str:
    lines = [f"name = {json.dumps(d['name'])}", f"duration_s = {d['duration_s']}", f"seed = {d['seed']}"]
    lines += ["[params]"] + [f"{k} = {v}" for k, v in d["params"].items()]
    lines += ["[agents]"] + [f"{k} = {json.dumps(v)}" for k, v in d["agents"].items()]
    for ev in d["events"]:
        lines += ["[[events]]"] + [f"{k} = {json.dumps(v)}" for k, v in ev.items()]
    return "\n".join(lines) + "\n"


def test_the_numba_warm_up_is_skipped_only_when_every_cached_module_has_a_fresh_index(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from types import SimpleNamespace

    from swarm.testing import agent

    pkg = tmp_path / "swarm"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mentions.py").write_text('"""Say cache=True in prose: no kernel here."""\n')
    kernels = pkg / "kernels.py"
    kernels.write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x\n")
    monkeypatch.setattr(agent, "find_spec", lambda name: SimpleNamespace(origin=str(pkg / "__init__.py")))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert not agent.numba_cache_looks_warm()  # no index at all
    index = pkg / "__pycache__" / "kernels.f-4.py311.nbi"
    index.write_bytes(b"")
    assert agent.numba_cache_looks_warm()
    st = kernels.stat()
    os.utime(kernels, (st.st_atime, index.stat().st_mtime + 60))  # the source changed since
    assert not agent.numba_cache_looks_warm()


@pytest.mark.timeout(60)
def test_a_process_set_names_the_logs_shows_who_exited_and_stops_the_rest(tmp_path: Path) -> None:
    from swarm.testing.process_set import ProcessSet

    ps = ProcessSet(tmp_path, "t-probe")
    quits = ps.spawn("tool", [sys.executable, "-c", "print('bye'); raise SystemExit(3)"], {})
    stays = ps.spawn("tool", [sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(60)"], {})
    try:
        assert (ps.log_path("tool"), ps.log_path("other")) == (tmp_path / "tool-2.log", tmp_path / "other.log")
        wait_until(lambda: quits.poll() is not None and "ready" in (tmp_path / "tool-1.log").read_text(), 30.0, "both")
        assert ps.running() == [stays.pid]
        assert ps.exited() == [f"tool (pid {quits.pid}) exited with code 3; tool.log ends:", "    bye"]
        assert [name for name, _tail in ps.log_tails()] == ["tool.log", "tool-1.log"]
        assert "----- tool.log\nbye" in ps.logs() and "----- tool-1.log\nready" in ps.logs()
        ps.close()
        assert ps.running() == [] and stays.returncode == -signal.SIGTERM
        with pytest.raises(RuntimeError, match="t-probe is closed"):
            ps.spawn("late", [sys.executable, "-c", "pass"], {})
    finally:
        if stays.poll() is None:
            stays.kill()
            stays.wait()
