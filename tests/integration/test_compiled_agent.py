"""Real agent processes with the kernels compiled ahead of time: they fly without numba in their memory.

What an agent process maps is read from /proc/<pid>/maps: with the compiled module in the cache it
maps the module and neither libllvmlite nor numba's extensions; switched off, it maps them again;
with an empty cache it flies with numba's kernels and starts the module's build in the background
(stopped here by its pid, from the build's lock file).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

import swarm.kernels as kernels
from swarm.testing import SwarmFleet, wait_until

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


def _maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def _running(pid: int) -> bool:
    """The process exists and has not ended (a zombie, waiting for the agent to reap it, has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _flying(fleet: SwarmFleet, ids: set[str]) -> bool:
    st = fleet.client.states(timeout_s=1.0)
    return set(st) >= ids and all(st[a].mode == "flying" for a in ids)


@pytest.fixture(scope="module")
def built() -> Path:
    """The compiled module of this code in the cache the agents use (built now if it is not there)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    out = subprocess.run([sys.executable, "-P", "-m", "agents.compiled", "build"], capture_output=True, text=True,
                         timeout=1700, env=env, cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    path = kernels.compiled_path(kernels.kernel_key())
    assert path.exists()
    return path


@pytest.mark.timeout(1800)
def test_agents_fly_with_the_compiled_kernels_and_without_numba(
    built: Path, swarm_fleet: Callable[..., SwarmFleet]
) -> None:
    fleet = swarm_fleet(2)
    off = fleet.start("uav2", 3.0, 3.0, env={"SWARM_COMPILED_KERNELS": "0"})
    fleet.client.set_target(1.0, 1.0, wait_s=0)
    wait_until(lambda: _flying(fleet, {"uav0", "uav1", "uav2"}), 60.0, "all three flying")
    for aid in ("uav0", "uav1"):
        maps = _maps(fleet.agent(aid).pid)
        assert built.name in maps, aid  # the compiled module is loaded ...
        assert "libllvmlite" not in maps and "/numba/" not in maps, aid  # ... and numba is not
    maps = _maps(off.pid)
    assert "libllvmlite" in maps and built.name not in maps  # switched off: numba's kernels


@pytest.mark.timeout(300)
def test_with_an_empty_cache_an_agent_flies_with_numba_and_builds_the_module_in_the_background(
    tmp_path: Path, swarm_fleet: Callable[..., SwarmFleet]
) -> None:
    cache = tmp_path / "kernels"
    fleet = swarm_fleet(0)
    a = fleet.start("uav0", env={kernels.CACHE_ENV: str(cache)})
    assert "libllvmlite" in _maps(a.pid)  # numba's kernels: nothing was compiled ahead for it
    lock = cache / (kernels.module_name(kernels.kernel_key()) + ".lock")
    holder = wait_until(lambda: lock.exists() and int(lock.read_text() or "0") or None, 120.0, "the build's lock")
    try:
        cmdline = Path(f"/proc/{holder}/cmdline").read_bytes().split(b"\0")
        assert b"agents.compiled" in cmdline and b"build" in cmdline  # the build, started by the agent
        assert os.getpgid(holder) != os.getpgid(a.pid)  # detached: stopping the fleet does not end it
    finally:
        os.kill(holder, signal.SIGTERM)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and _running(holder):
            time.sleep(0.1)
        assert not _running(holder)
