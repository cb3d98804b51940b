"""Section 3 of the fleet benchmark: an agent's start-up, from spawn to its first plan.

One plain agent at a time joins an empty fleet watched by a raw Zenoh peer session here, and the
times from just before `Popen` are taken from what that session receives: the liveliness token, the
first state and the first state with mode 'flying' (`STARTUP_DEFS` defines each). The numba cache
is cold for the first run (a fresh `NUMBA_CACHE_DIR`) and warm for the others (the same folder
again). So is Python's bytecode: the agents write and read it under a `PYTHONPYCACHEPREFIX` of the
run's own, as an installed package has its `.pyc` files, whatever this shell's
PYTHONDONTWRITEBYTECODE says; a start that compiles every module from source at each start (that
variable set, no cache) is measured beside it. Nothing is measured inside the agent.
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from fleet_roles import agent_cmd, raw_config
from fleet_run import fleet_keys
from harness import HOST, Procs, median_fields, wait_for

STARTUP_DEFS = {
    "t0": "time.time() in the benchmark just before subprocess.Popen of the agent",
    "token": "the benchmark's liveliness subscriber sees the agent's token (receipt time)",
    "first_state": "t_s (sender clock, same host) of the first state received",
    "first_plan": "'no-climb': t_s of the first state with mode 'flying' (takeoff_z_m = 0.05 so the agent "
    "is flying at tick 1 and plans in that tick; the state is put up to 50 ms later). 'default': the "
    "same with the default 1 m takeoff, so it includes the simulated climb",
    "cold": "NUMBA_CACHE_DIR and SWARM_KERNEL_CACHE = fresh empty dirs (numba compiles, no compiled kernels); "
    "warm = those dirs again, once the build the cold agent started in the background has put the compiled "
    "kernels there (cold_build_s: from its spawn to the module's file)",
    "bytecode": "warm runs read Python's bytecode from a PYTHONPYCACHEPREFIX of the run's own, which the cold run "
    "filled (as pip's install of the wheel compiles it); nobytecode_runs: warm no-climb starts with "
    "PYTHONDONTWRITEBYTECODE=1 and no cache, every module compiled from source at each start",
    "kernels": "warm_runs / warm_median: the agent as it starts by default (the compiled kernels once built); "
    "numba_warm_runs / numba_warm_median: the same with SWARM_COMPILED_KERNELS=0 (numba's kernels), interleaved",
}
COMPILED_GLOB = "swarm_kernels_*.so"  # agents.compiled's modules in a kernel cache


def startup_once(
    tmp: Path,
    numba_dir: Path | None,
    variant: str,
    secure: bool = False,
    env: dict[str, str] | None = None,
    timeout_s: float = 120.0,
    pycache: Path | None = None,
) -> dict[str, Any]:
    """One agent into an empty fleet watched by a peer session here; times from just before Popen.

    Args:
        tmp: the logs go here.
        numba_dir: the agent's NUMBA_CACHE_DIR (None: numba's default cache, as the fleets use).
        variant: "default" (the 1 m take-off) or "no-climb" (flying from tick 1).
        secure: the agent with keys (a throwaway CA; it checks its identity and holds the access
            rules), over mutual TLS to the watching session (the fleet's observer).
        env: more of the agent's environment (its kernel cache, SWARM_COMPILED_KERNELS).
        pycache: where the agent writes and reads its bytecode (PYTHONPYCACHEPREFIX, with
            PYTHONDONTWRITEBYTECODE lifted); None: as this process's environment says.
        timeout_s: how long its first flying state may take (a cold start compiles for minutes on a busy host).
    """
    import msgpack
    import zenoh

    from swarm.bus.zenoh_config import free_port

    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    proto = "tls" if secure else "tcp"
    watch_ep = f"{proto}/{HOST}:{free_port()}"
    ep = f"{proto}/{HOST}:{free_port()}"
    watch_cfg = raw_config(watch_ep, [])
    if secure:
        from swarm.security import node_security

        keys = fleet_keys(tmp, fleet, ["uav0"])
        link = node_security(keys, "observer", enforce=False)["transport"]["link"]
        watch_cfg.insert_json5("transport/link/protocols", json.dumps(link["protocols"]))
        watch_cfg.insert_json5("transport/link/tls", json.dumps(link["tls"]))
        extra_keys = ["--keys", str(keys)]
    else:
        extra_keys = []
    extra_env = dict(env or {})
    ev: dict[str, float] = {}
    lock = threading.Lock()

    def on_alive(smp: Any) -> None:
        if smp.kind == zenoh.SampleKind.PUT:
            with lock:
                ev.setdefault("token", time.time())

    def on_state(smp: Any) -> None:
        d = msgpack.unpackb(smp.payload.to_bytes())
        with lock:
            ev.setdefault("first_state", d["t_s"])
            ev.setdefault("first_state_rx", time.time())
            if d["mode"] == "flying":
                ev.setdefault("first_flying_state", d["t_s"])

    extra: list[str] = []
    if variant == "no-climb":
        cfg = tmp / "noclimb.toml"
        cfg.write_text("takeoff_z_m = 0.05\n")  # within TAKEOFF_TOL of z=0: flying, and planning, from tick 1
        extra = ["--config", str(cfg)]
    procs = Procs(tmp)
    with zenoh.open(watch_cfg) as s:
        subs = [
            s.liveliness().declare_subscriber(f"swarm/{fleet}/alive/*", on_alive, history=True),
            s.declare_subscriber(f"swarm/{fleet}/state/**", on_state),
        ]
        try:
            env = {"NUMBA_CACHE_DIR": str(numba_dir)} if numba_dir else {}  # None: numba's own cache
            env.update(extra_env)
            if pycache is not None:
                env.update(PYTHONPYCACHEPREFIX=str(pycache), PYTHONDONTWRITEBYTECODE="")  # empty: unset
            cmd = agent_cmd(fleet, "uav0", 0.0, 0.0, ep, [watch_ep], *extra, *extra_keys)
            t_spawn = time.time()
            procs.spawn(cmd, "startup", env=env)
            wait_for(lambda: "first_flying_state" in ev, timeout_s, "first flying state", period_s=0.005, procs=procs)
        finally:
            procs.close()
            for sub in subs:
                sub.undeclare()
    return {k: round(v - t_spawn, 4) for k, v in ev.items()}


def run_startup(
    tmp: Path, warm_runs: int, cold: bool = True, variants: tuple[str, ...] = ("default", "no-climb")
) -> dict[str, Any]:
    """One cold start-up (unless not `cold`), then `warm_runs` of each of `variants` interleaved, and the medians.

    Without the cold run the warm ones use numba's own cache, which the fleets flown before have filled.

    Returns:
        The `startup` record of bench_fleet.json: `definitions`, `cold`, `warm_runs`, `warm_median`.
    """
    out: dict[str, Any] = {"definitions": STARTUP_DEFS}
    env: dict[str, str] = {}
    pyc = Path(tempfile.mkdtemp(prefix="pycache-bench-", dir=tmp))  # the agents' bytecode, from the first start on
    if cold:
        numba_dir: Path | None = Path(tempfile.mkdtemp(prefix="numba-bench-", dir=tmp))
        kernel_dir = Path(tempfile.mkdtemp(prefix="kernels-bench-", dir=tmp))
        env = {"SWARM_KERNEL_CACHE": str(kernel_dir)}
        t0 = time.monotonic()
        # fills numba_dir and the bytecode, and starts the compiled kernels' build
        out["cold"] = startup_once(tmp, numba_dir, "no-climb", env=env, timeout_s=900.0, pycache=pyc)
        out["cold_build_s"] = wait_compiled(kernel_dir, t0)
    else:
        numba_dir = None
        startup_once(tmp, numba_dir, "no-climb", pycache=pyc)  # not measured: writes the bytecode
    warm: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    plain: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    source: list[dict[str, Any]] = []
    no_pyc = {**env, "PYTHONDONTWRITEBYTECODE": "1"}
    for _ in range(warm_runs):  # interleaved
        for v in variants:
            warm[v].append(startup_once(tmp, numba_dir, v, env=env, pycache=pyc))
            plain[v].append(startup_once(tmp, numba_dir, v, env={**env, "SWARM_COMPILED_KERNELS": "0"}, pycache=pyc))
        source.append(startup_once(tmp, numba_dir, "no-climb", env=no_pyc))
    out["warm_runs"] = warm
    out["warm_median"] = {v: median_fields(rs) for v, rs in warm.items()}
    out["numba_warm_runs"] = plain
    out["numba_warm_median"] = {v: median_fields(rs) for v, rs in plain.items()}
    out["nobytecode_runs"] = source
    out["nobytecode_median"] = median_fields(source)
    return out


def wait_compiled(kernel_dir: Path, t0: float, timeout_s: float = 900.0) -> float | None:
    """Seconds from `t0` until a compiled kernels' module is in `kernel_dir` (None: none within `timeout_s`).

    A tree without compiled kernels has no such build: it returns None at once.
    """
    if not (Path(__file__).resolve().parents[1] / "agents" / "compiled.py").exists():
        return None
    while time.monotonic() - t0 < timeout_s:
        if any(kernel_dir.glob(COMPILED_GLOB)):
            return round(time.monotonic() - t0, 1)
        if any(kernel_dir.glob("*.failed.log")):
            return None
        time.sleep(0.5)
    return None
