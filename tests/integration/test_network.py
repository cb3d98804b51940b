"""Real agent processes on a bad network (docs/network.md): an impaired receive path, and kill -9 + restart.

Every fleet comes from the package's own pytest plugin (`swarm_fleet`, swarm/testing/plugin.py), or from
`swarm launch`, on loopback only.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest

from swarm.processes import stop_group
from swarm.testing import SwarmFleet

REPO = Path(__file__).resolve().parents[2]
THREE = {"uav0": (-1.5, 0.0), "uav1": (1.5, 0.0), "uav2": (0.0, 2.0)}


@pytest.mark.timeout(120)
def test_launch_at_0_3_s_and_20_percent_loss_keeps_separation(tmp_path: Path) -> None:
    """paper-4.4's first target over three processes, each emulating 0.3 s, 0.05 s jitter and 20 % loss."""
    scn = tomllib.loads((REPO / "scenarios/paper-4.4.toml").read_text())
    scn["duration_s"], scn["events"] = 12.0, scn["events"][:1]
    scn["network"] = {"delay_s": 0.3, "jitter_s": 0.05, "loss": 0.2}
    path = tmp_path / "impaired.toml"
    path.write_text(_toml(scn))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "swarm.cli", "launch", str(path), "--out", str(out), "--json"]
    proc = subprocess.Popen(
        [*cmd, "--fleet", f"t-impair-{os.getpid()}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=110)
    except subprocess.TimeoutExpired:
        stop_group(proc, 15.0, signal.SIGTERM)
        proc.communicate()
        raise
    assert proc.returncode == 0, stderr[-4000:]
    m = json.loads(stdout)
    assert m["agents"] == 3 and m["safety_violations"] == 0 and m["min_separation_m"] > 0.8, m
    logs = "".join(p.read_text() for p in (out / "agents").glob("uav*.log"))
    assert "impaired" in logs  # the agents said that they emulate a bad network


@pytest.mark.timeout(120)
def test_kill_9_mid_mission_and_the_restarted_agent_resumes_its_target(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(3, positions=list(THREE.values()))
    fl = fleet.client
    res = fl.set_target(0.0, -2.0, radius_m=0.0, agent="uav2", wait_s=10.0)  # its own target
    assert res.ok
    fleet.wait_until(lambda: fl.states()["uav2"].goal_status == "going", 10.0, "uav2 on its way")
    first = fleet.agent("uav2").pid
    fleet.kill("uav2")  # SIGKILL: its mission existed only in its memory and its last states
    again = fleet.restart("uav2")
    assert again.pid != first
    st = fleet.wait_until(
        lambda: (s := fl.states().get("uav2")) is not None and s.target_m is not None and s,
        5.0,
        "the restarted uav2 to carry a target",
    )
    assert st.target_m[:2] == (0.0, -2.0) and st.cmd_id == res.cmd_id
    fleet.wait_arrived(["uav2"], timeout_s=40.0)


def _toml(data: dict) -> str:
    """A small TOML writer for scenario dicts: scalars, lists, tables and arrays of tables."""

    def val(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines: list[str] = []
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in data.items() if isinstance(v, list) and v and isinstance(v[0], dict)}
    lines += [f"{k} = {val(v)}" for k, v in data.items() if k not in tables and k not in arrays]
    for k, t in tables.items():
        lines += ["", f"[{k}]", *(f"{kk} = {val(vv)}" for kk, vv in t.items())]
    for k, rows in arrays.items():
        for row in rows:
            lines += ["", f"[[{k}]]", *(f"{kk} = {val(vv)}" for kk, vv in row.items())]
    return "\n".join(lines) + "\n"
