"""An agent process's kernels compiled ahead of time against numba's: memory, start and speed.

    python benchmarks/bench_compiled.py [--repeats N] [--ticks N] [--quick] [--out FILE]

First the compiled module for this code is built unless the per-user cache holds it
(`python -m agents.compiled build`, its wall time reported). Then, interleaved, `--repeats` child
processes of each kind (default 5), each a fresh interpreter doing what the agent process does
before it joins (`agents.compiled.prefer_compiled`, the runtime's imports, `warm_up`), then flying
one agent of a `CoreBatch` beside a moving peer and two obstacles for `--ticks` control periods
(default 3000), each tick timed (`time.perf_counter_ns` around `CoreBatch.tick`):

- compiled: the agent's default, the compiled kernels (numba never imported);
- numba: the same with SWARM_COMPILED_KERNELS=0, numba's kernels from its warm cache.

Per kind, medians over the children: seconds from spawn to the imports done and to the warm-up
done (the parent's clock at spawn, the child's `time.time()`: same host), VmRSS and USS
(Private_Clean + Private_Dirty of /proc/self/smaps_rollup) after the warm-up and after the flight,
and the tick's median and 99th percentile in microseconds. No Zenoh session: the agent's own code
and kernels alone (benchmarks/compare.py measures whole fleets).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from harness import add_out_option, add_quick_option, run_meta, write_json

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
sys.modules.setdefault("scipy", None)
from agents.compiled import prefer_compiled
kernels = prefer_compiled()
import agents.live.runtime  # noqa: F401  (what the agent process imports)
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.warmup import _peer_state, encode_target, warm_up
from swarm.wire.messages import CircleObstacleMsg, SegmentObstacleMsg, encode
t_imported = time.time()
warm_up(AgentConfig(id="bench"))
t_warm = time.time()

def mem():
    rss = uss = 0
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024
    for line in open("/proc/self/smaps_rollup"):
        if line.startswith(("Private_Clean:", "Private_Dirty:")):
            uss += int(line.split()[1]) / 1024
    return rss, uss

rss_warm, uss_warm = mem()
b = CoreBatch([AgentConfig(id="uav0", fleet="f", seed=3)])
b.collect_plan_times = False
b.handle_obstacle("swarm/f/obstacle/o0", encode(CircleObstacleMsg(
    kind="circle", centre_m=(1.5, 2.0), radius_m=0.4)), 0.0)
b.handle_obstacle("swarm/f/obstacle/o1", encode(SegmentObstacleMsg(
    kind="segment", a_m=(-1.0, -1.5), b_m=(3.0, -1.5), radius_m=0.1)), 0.0)
b.handle_command(0, "swarm/f/cmd/target", encode_target("f"), 0.0)
dt = b.control_dt_s
ns = []
for k in range(int(sys.argv[1])):
    t = k * dt
    b.accept_state(0, _peer_state(0.5 + 0.001 * k).model_copy(update={"seq": 2 + k, "t_s": t}), t)
    t0 = time.perf_counter_ns()
    b.tick(t)
    ns.append(time.perf_counter_ns() - t0)
rss_end, uss_end = mem()
ns.sort()
print(json.dumps({
    "kernels": kernels, "numba_imported": "numba" in sys.modules or "llvmlite" in sys.modules,
    "t_imported": t_imported, "t_warm": t_warm, "rss_warm_mib": rss_warm, "uss_warm_mib": uss_warm,
    "rss_end_mib": rss_end, "uss_end_mib": uss_end, "tick_median_us": ns[len(ns) // 2] / 1e3,
    "tick_p99_us": ns[int(0.99 * (len(ns) - 1))] / 1e3, "plans": int(b.ist[0, 2]),
}))
"""

KINDS = {"compiled": {}, "numba": {"SWARM_COMPILED_KERNELS": "0"}}


def _env(extra: dict[str, str]) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def build() -> dict[str, Any]:
    """Build the compiled module unless the cache holds it; its status line and the wall seconds."""
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-P", "-m", "agents.compiled", "build"], capture_output=True, text=True,
                         timeout=1800, env=_env({}), cwd=ROOT)  # fmt: skip
    status = subprocess.run([sys.executable, "-P", "-m", "agents.compiled", "status"], capture_output=True,
                            text=True, timeout=120, env=_env({}), cwd=ROOT)  # fmt: skip
    return {"ok": out.returncode == 0, "wall_s": round(time.monotonic() - t0, 1), "status": status.stdout.strip(),
            "log": (out.stdout + out.stderr)[-500:]}  # fmt: skip


def child(kind: str, ticks: int) -> dict[str, Any]:
    """One child process of `kind`; its figures, times from its spawn."""
    t_spawn = time.time()
    out = subprocess.run([sys.executable, "-P", "-c", CHILD, str(ticks)], capture_output=True, text=True,
                         timeout=900, env=_env(KINDS[kind]), cwd=ROOT)  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"{kind} child failed:\n{out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["imported_s"] = round(r.pop("t_imported") - t_spawn, 4)
    r["warm_s"] = round(r.pop("t_warm") - t_spawn, 4)
    return r


def main(argv: list[str] | None = None) -> int:
    """Run the children and write the JSON (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=None, help="children of each kind (default 5, quick 1)")
    ap.add_argument("--ticks", type=int, default=None, help="control periods flown by each (default 3000, quick 300)")
    add_quick_option(ap, "one child of each kind, 300 ticks")
    add_out_option(ap, "bench_compiled")
    a = ap.parse_args(argv)
    repeats = a.repeats or (1 if a.quick else 5)
    ticks = a.ticks or (300 if a.quick else 3000)
    built = build()
    print(f"compiled module: {built['status']} ({built['wall_s']} s)", flush=True)
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in KINDS}
    for _ in range(repeats):  # interleaved
        for kind in KINDS:
            runs[kind].append(child(kind, ticks))
    fields = ("imported_s", "warm_s", "rss_warm_mib", "uss_warm_mib", "rss_end_mib", "uss_end_mib", "tick_median_us",
              "tick_p99_us")  # fmt: skip
    med = {k: {f: round(statistics.median(r[f] for r in rs), 3) for f in fields} for k, rs in runs.items()}
    for k, rs in runs.items():
        med[k]["kernels"] = sorted({r["kernels"] for r in rs})
        med[k]["numba_imported"] = any(r["numba_imported"] for r in rs)
    print(f"{'median of ' + str(repeats):18s} {'compiled':>10s} {'numba':>10s} {'ratio':>6s}")
    for f in fields:
        c, n = med["compiled"][f], med["numba"][f]
        print(f"{f:18s} {c:10.3f} {n:10.3f} {c / n if n else float('nan'):6.2f}")
    print(f"kernels: {med['compiled']['kernels']} / {med['numba']['kernels']}; numba imported: "
          f"{med['compiled']['numba_imported']} / {med['numba']['numba_imported']}")  # fmt: skip
    write_json(a.out, {"meta": {**run_meta(), "quick": a.quick, "repeats": repeats, "ticks": ticks},
                       "build": built, "median": med, "runs": runs})  # fmt: skip
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
