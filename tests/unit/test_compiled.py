"""The kernels compiled ahead of time: the same flight to the bit as numba's, without numba, and their cache.

The module is built once for this code (`python -m agents.compiled build`, into the cache that
$SWARM_KERNEL_CACHE names, else the user's; a minute or two of compiling on a cold numba cache) and
then loaded by child processes, each a fresh interpreter: one flies a scripted flight with numba's
kernels, one with the compiled ones, and their arrays must be equal byte for byte.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import swarm.kernels as kernels
from agents import compiled

ROOT = Path(__file__).resolve().parents[2]

# A flight of three agents of one batch, next to a moving peer and two obstacles, through takeoff,
# targets, a peer that leaves and joins again, and a plan forced by hand: every kernel of the tick.
_FLIGHT = """
import json, sys
import numpy as np
sys.modules.setdefault("scipy", None)
mode = sys.argv[1]
if mode == "compiled":
    from swarm import kernels
    assert kernels.use_compiled(kernels.compiled_path(kernels.kernel_key())), "no compiled module"
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.warmup import _peer_state, encode_target, warm_up
from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg, encode
from swarm.world.neighbourhood import NeighbourTable
warm_up(AgentConfig(id="w"))
cfgs = [AgentConfig(id=f"uav{k}", fleet="f", x0_m=1.5 * k, y0_m=0.3 * k, seed=7 + k) for k in range(3)]
b = CoreBatch(cfgs)
b.collect_plan_times = False
b.handle_obstacle("swarm/f/obstacle/o0", encode(CircleObstacleMsg(
    kind="circle", centre_m=(1.5, 2.0), radius_m=0.4)), 0.0)
b.handle_obstacle("swarm/f/obstacle/o1", encode(SegmentObstacleMsg(
    kind="segment", a_m=(-1.0, -1.5), b_m=(3.0, -1.5), radius_m=0.1)), 0.0)
target = encode_target("f")
for i in range(3):
    b.handle_command(i, "swarm/f/cmd/target", target, 0.0)
dt = b.control_dt_s
for k in range(400):
    t = k * dt
    peer = _peer_state(0.5 + 0.01 * k).model_copy(update={"seq": 2 + k, "t_s": t})
    for i in range(3):
        b.accept_state(i, peer, t)
    if k == 200:
        b.peer_left(0, "warm-up-peer", t)
    if k == 220:
        b.peer_joined(0, "warm-up-peer")
    if k == 300:
        b.plan_now(1, t, np.array([0.5, 1.0, 1.0]))
    b.tick(t)
table = NeighbourTable()
table.update(_peer_state(1.0), 0.0)
near = table.around(0.0, 0.0, 3.0, 0.0, 3.0, 1.2, stale_s=0.5, hear_m=3.0, lost_s=np.inf)
tb = b.tables
arrays = {"fs": b.fs, "ist": b.ist, "xs": b.xs, "rng": b.rng, "nbrs": b.nbrs, "count": tb.count, "peer": tb.peer,
          "tf": tb.tf, "seq": tb.seq, "flags": tb.flags}
from swarm import kernels
out = {k: np.ascontiguousarray(v).tobytes().hex() for k, v in arrays.items()}
out["near"] = repr(near)
out["numba"] = "numba" in sys.modules or "llvmlite" in sys.modules
out["fallbacks"] = kernels.fallbacks
out["plans"] = int(b.ist[:, 2].sum())
print(json.dumps(out))
"""


def _tree_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def _fly(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-P", "-c", _FLIGHT, mode], capture_output=True, text=True, timeout=600,
                         env=_tree_env(), cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def built() -> Path:
    """The compiled module for this code, built now unless the cache holds it."""
    path = kernels.compiled_path(kernels.kernel_key())
    if not path.exists():
        out = subprocess.run([sys.executable, "-P", "-m", "agents.compiled", "build"], capture_output=True, text=True,
                             timeout=1700, env=_tree_env(), cwd=ROOT)  # fmt: skip
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    assert path.exists()
    return path


@pytest.mark.timeout(1800)
def test_the_compiled_kernels_fly_the_same_flight_to_the_bit_without_numba(built: Path) -> None:
    jit, aot = _fly("numba"), _fly("compiled")
    assert jit["numba"] and not aot["numba"]  # the compiled flight never imported numba nor llvmlite
    assert aot["fallbacks"] == {}  # every kernel it called was in the module
    assert jit["plans"] > 10  # it planned, many times
    for k in ("fs", "ist", "xs", "rng", "nbrs", "count", "peer", "tf", "seq", "flags", "near"):
        assert aot[k] == jit[k], k


_PLAN = """
import json, sys
import numpy as np
from swarm import kernels
if sys.argv[1] == "compiled":
    assert kernels.use_compiled(kernels.compiled_path(kernels.kernel_key())), "no compiled module"
import swarm
scene = dict(position_m=np.zeros(2), target_m=np.array([3.0, 1.0]), neighbours_m=np.array([[1.0, 0.2], [0.5, -1.0]]),
             desired_m=np.full(2, 1.5), obstacles_m=np.array([[1.2, 1.0]]))
h = swarm.plan(**scene, seed=3)
print(json.dumps({"h": h.tolist(), "cost_h": swarm.cost(h, **scene), "cost_0": swarm.cost(np.zeros(2), **scene),
                  "numba": "numba" in sys.modules, "fallbacks": kernels.fallbacks}))
"""


@pytest.mark.timeout(1800)
def test_plan_works_in_a_process_that_flies_the_compiled_kernels(built: Path) -> None:
    """An agent's process (compiled kernels) holds no kernel of `swarm.plan`'s fast path: a call there takes
    the checked path, whose kernels run as plain Python, and gives numba's plan (it raised AttributeError)."""
    got = {}
    for mode in ("numba", "compiled"):
        out = subprocess.run([sys.executable, "-P", "-c", _PLAN, mode], capture_output=True, text=True, timeout=600,
                             env=_tree_env(), cwd=ROOT)  # fmt: skip
        assert out.returncode == 0, out.stderr[-3000:]
        got[mode] = json.loads(out.stdout.strip().splitlines()[-1])
    jit, aot = got["numba"], got["compiled"]
    assert not aot["numba"] and aot["fallbacks"]  # no numba: the plan's kernels ran as Python, counted
    assert aot["cost_h"] < aot["cost_0"]  # a plan that moves toward the target, never worse than h = 0
    assert aot["h"] == pytest.approx(jit["h"], abs=1e-9)


_NOGIL = """
import json
from agents.compiled import entry_signatures
from agents.config import AgentConfig
from agents.warmup import warm_up
import sys
warm_up(AgentConfig(id="x"))
flags = {f"{m}.{n}": bool(getattr(sys.modules[m], n).targetoptions.get("nogil")) for m, n in entry_signatures()}
print(json.dumps(flags))
"""


def test_every_kernel_the_agent_calls_from_python_is_nogil() -> None:
    """The module's wrappers release the GIL only if every kernel it exports is nogil (agents.compiled.build):
    one without would make the state callback wait for every tick again."""
    out = subprocess.run([sys.executable, "-P", "-c", _NOGIL], capture_output=True, text=True, timeout=600,
                         env=_tree_env(), cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    flags = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(flags) >= 10 and all(flags.values()), flags


def test_a_kernel_missing_from_the_module_runs_as_python_and_is_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    def double(x: float) -> float:
        return 2.0 * x

    monkeypatch.setattr(kernels, "fallbacks", {})
    k = kernels.PlainKernel(double)
    assert k(1.5) == 3.0 and k(2.0) == 4.0
    assert kernels.fallbacks == {f"{__name__}.test_a_kernel_missing_from_the_module_runs_as_python_and_is_counted"
                                 ".<locals>.double": 2}  # fmt: skip


def test_the_key_changes_with_any_source_of_the_packages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for pkg in kernels.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(kernels, "package_root", lambda: tmp_path)
    k0 = kernels.kernel_key()
    assert kernels.kernel_key() == k0
    (tmp_path / "sim" / "a.py").write_text("x = 2\n")
    assert kernels.kernel_key() != k0
    monkeypatch.setattr(kernels, "_cpu_id", lambda: b"another cpu")
    assert kernels.kernel_key() not in (k0,)


def test_the_cache_folder_is_the_users_unless_named(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(kernels.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernels.cache_dir() == tmp_path / "xdg" / "zenoh-swarm" / "kernels"
    monkeypatch.setenv(kernels.CACHE_ENV, str(tmp_path / "mine"))
    assert kernels.cache_dir() == tmp_path / "mine"
    assert kernels.compiled_path("ab" * 32).parent == tmp_path / "mine"


def _no_module(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[Path]:
    """An empty cache in tmp_path; returns the list `start_build` appends its folder to instead of building."""
    monkeypatch.setenv(kernels.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(compiled.OFF_ENV, raising=False)
    started: list[Path] = []
    monkeypatch.setattr(compiled, "start_build", started.append)
    monkeypatch.setattr(compiled, "_pending", [])
    return started


def test_without_the_module_an_agent_keeps_numba_and_starts_one_build(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    started = _no_module(monkeypatch, tmp_path)
    assert compiled.prefer_compiled() == "numba"
    assert started == []  # not yet: the agent's warm-up first fills numba's cache
    compiled.start_pending_build()
    compiled.start_pending_build()
    assert started == [tmp_path]  # once


def test_no_build_while_one_runs_nor_after_one_failed(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    started = _no_module(monkeypatch, tmp_path)
    _, lock, failed = compiled._paths(kernels.kernel_key())
    lock.write_text(str(os.getpid()))  # a live builder
    assert compiled.prefer_compiled() == "numba" and started == []
    lock.unlink()
    failed.write_text("CompileError: no C compiler\n")
    assert compiled.prefer_compiled() == "numba" and started == []


def test_off_means_numba_and_no_build(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    started = _no_module(monkeypatch, tmp_path)
    monkeypatch.setenv(compiled.OFF_ENV, "0")
    assert compiled.prefer_compiled() == "numba (off)" and started == []


def test_a_dead_builders_lock_is_taken_over_a_live_ones_is_not(tmp_path: Path) -> None:
    lock = tmp_path / "x.lock"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(str(dead.pid))
    assert compiled._take_lock(lock)
    assert lock.read_text() == str(os.getpid())
    assert not compiled._take_lock(lock)  # held by a live process (this one)


def test_a_module_that_is_not_there_or_too_late_is_not_used(tmp_path: Path) -> None:
    assert not kernels.use_compiled(tmp_path / "nothing.so")
    import agents.tick  # noqa: F401  (kernels decorated already in this process)

    (tmp_path / "x.so").write_bytes(b"")
    assert kernels.compiled() is None and not kernels.use_compiled(tmp_path / "x.so")
