"""A host's wake-up in one process: CPU per wake-up of a host of K agents beside another one.

    python benchmarks/bench_host.py [--quick] [--agents 250] [--ticks 150] [--repeats 3] [--out FILE]

Two hosts of K agents each (`agents.live.host`: one `CoreBatch`, the host's state subscriptions,
liveliness and fleet-wide inputs, `BatchStep`) share one in-memory network (`swarm.bus.memory_bus`)
in place of Zenoh. Their agents stand on the large-fleet grid of scenarios/scale-lattice.toml (2.5 m
apart, cells of 2.5 m, the large-fleet profile: 10 Hz, states taken at the tick), host B's beside
host A's, and each flies to a goal 5 m east and 3 m north of its start, so agents cross cells and
hear each other's hosts as in a launch. The agents' clocks run at 10 Hz of virtual time, one period
for each step of both hosts (B half a period after A, as a launch spreads its hosts), however
long the in-memory network takes to deliver (a host's loop would sleep out the rest of its
period); the agents' log (their health, as in a launch) is kept out of the output. The thread's
CPU time of host A's wake-up (`BatchStep`) and of its spare time (`BatchStep.spare`) is
measured, not that of its puts (the in-memory network's deliveries stand in for Zenoh's, which
run on Zenoh's threads). After 5 wake-ups not counted, the median and p90 over the wake-ups, the
median of those over `--repeats` runs (each in a fresh process); `health_not_ok`: host A's agents
whose health was not ok at the end.

What it is for: the Python of a host's wake-up (its agents' inputs, the states taken, packed and
handed on, their answers) without the noise of a launch, whose late periods swing from run to run
on a shared 2-core machine; `compare.py --only hosttick REF` runs it on REF and the tree side by side.
`--quick`: 20 agents per host, 20 wake-ups, one run (its JSON says "quick": true).

Writes benchmarks/results/bench_host.json.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path


def measure(k: int, ticks: int) -> dict[str, object]:
    """One run in this process: host A's CPU per wake-up (ms), median and p90, and what it heard."""
    import agents
    from agents import handover
    from agents.batch import CoreBatch
    from agents.config import AgentConfig
    from agents.live.host import BatchStep, host_states_for
    from agents.live.host_inputs import HostInputs
    from agents.live.host_members import HostMembers
    from agents.live.receive import shared_state_parser
    from agents.live.runtime import AgentRuntime, LinkOptions
    from agents.warmup import warm_up
    from swarm.bus.memory_bus import MemoryNetwork
    from swarm.wire.messages import HealthMsg, TargetCmd

    handover.GET_TIMEOUT_S = 0.01  # a joiner's gets: nobody answers them before the hosts step
    net = MemoryNetwork()
    side = math.ceil(math.sqrt(2 * k))  # both hosts on one square grid, B's rows after A's
    fleet = "bench-host"

    def host(first: int) -> tuple[BatchStep, list[AgentRuntime]]:
        cfgs = [
            AgentConfig(id=f"u{n}", fleet=fleet, x0_m=2.5 * (n % side), y0_m=2.5 * (n // side), seed=n,
                        control_rate_hz=10.0, state_rate_hz=10.0, state_delivery="tick", state_express=False,
                        cell_m=2.5, takeoff_z_m=0.05, params={"dd_ij_m": 2.0, "range_m": 2.5, "d_obs_m": 2.5})
            for n in range(first, first + k)
        ]  # fmt: skip
        batch = CoreBatch(cfgs, parallel=False)
        stop = threading.Event()
        runs = [AgentRuntime(c, stop, LinkOptions(), shared_state_parser(), batch, i) for i, c in enumerate(cfgs)]
        t, t0 = net.transport(), time.monotonic()
        hs = host_states_for(runs, t, batch, t0)
        hm = HostMembers(t, fleet, cfgs[0].id, lambda: time.monotonic() - t0)
        hi = HostInputs(t, fleet, k)
        for a in runs:
            a.host_members, a.host_inputs = hm, hi
            if not a.start(t, True, t0):
                raise RuntimeError(f"{a.cfg.id} did not start")
        hm.joined(time.monotonic() - t0)
        hi.open_queryables()
        for a in runs:
            x, y = a.core.position_xy
            a.core.batch.apply_command(a.core.row, TargetCmd(cmd_id="go", x_m=x + 5.0, y_m=y + 3.0))
        return BatchStep(batch, runs, hs, hm, hi), runs

    warm_up(AgentConfig(id="w", fleet=fleet), host=True)
    a_step, a_runs = host(0)
    b_step, b_runs = host(k)
    mono, wall = [time.monotonic()], [time.time()]  # from here the agents' clocks are virtual
    time.monotonic = lambda: mono[0]  # type: ignore[assignment]
    time.time = lambda: wall[0]  # type: ignore[assignment]
    step_s, spare_s = [], []
    for n in range(5 + ticks):
        c0 = time.thread_time()
        a_step(1)
        c1 = time.thread_time()
        for a in a_runs:
            a.flush()
        c2 = time.thread_time()
        a_step.spare()
        c3 = time.thread_time()
        mono[0] += 0.05  # host B wakes half a period after A, as a launch spreads its hosts' ticks
        wall[0] += 0.05
        b_step(1)
        for a in b_runs:
            a.flush()
        b_step.spare()
        mono[0] += 0.05
        wall[0] += 0.05
        if n >= 5:
            step_s.append(c1 - c0)
            spare_s.append(c3 - c2)
    total = sorted(a + b for a, b in zip(step_s, spare_s, strict=True))
    step_s.sort()
    spare_s.sort()
    hs = a_step.host_states
    assert hs is not None
    return {
        "root": str(Path(agents.__file__).resolve().parents[1]),
        "agents": k,
        "ticks": ticks,
        "cpu_ms_median": 1e3 * total[len(total) // 2],
        "cpu_ms_p90": 1e3 * total[int(0.9 * (len(total) - 1))],
        "step_ms_median": 1e3 * step_s[len(step_s) // 2],
        "spare_ms_median": 1e3 * spare_s[len(spare_s) // 2],
        "samples_per_tick": hs.samples / (5 + ticks),
        "health_not_ok": sum(not HealthMsg.wire_ok(a.core.batch.health_wire(a.core.row)) for a in a_runs),
    }


def child_main(argv: list[str]) -> int:
    """`--child K TICKS OUT`: one run, its JSON to OUT (what compare.py runs with a tree on PYTHONPATH)."""
    k, ticks, out = int(argv[0]), int(argv[1]), argv[2]
    Path(out).write_text(json.dumps(measure(k, ticks)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run `--repeats` fresh processes of this tree, print the medians and write the JSON."""
    import argparse
    import statistics
    import tempfile

    from harness import add_out_option, add_quick_option, run_meta, write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_quick_option(ap, "20 agents per host, 20 wake-ups, one run")
    ap.add_argument("--agents", type=int, default=None, help="agents per host (250)")
    ap.add_argument("--ticks", type=int, default=None, help="wake-ups measured per run (150)")
    ap.add_argument("--repeats", type=int, default=None, help="runs, each in a fresh process (3)")
    add_out_option(ap, "bench_host")
    a = ap.parse_args(argv)
    k = a.agents or (20 if a.quick else 250)
    ticks = a.ticks or (20 if a.quick else 150)
    repeats = a.repeats or (1 if a.quick else 3)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            out = Path(tmp) / f"run{r}.json"
            cmd = [sys.executable, "-P", str(Path(__file__).resolve()), "--child", str(k), str(ticks), str(out)]
            done = subprocess.run(cmd, timeout=1800, cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True)  # fmt: skip
            if done.returncode != 0:  # the agents' own log lines (health) go to stderr: its end says why
                print("\n".join(done.stderr.splitlines()[-20:]), file=sys.stderr)
                return 1
            runs.append(json.loads(out.read_text()))
            got = runs[-1]
            print(f"run {r + 1}: host of {k}: CPU per wake-up median {got['cpu_ms_median']:.2f} ms "
                  f"(step {got['step_ms_median']:.2f}, spare {got['spare_ms_median']:.2f}), p90 "
                  f"{got['cpu_ms_p90']:.2f} ms; {got['samples_per_tick']:.0f} states a wake-up",
                  flush=True)  # fmt: skip
    fields = ("cpu_ms_median", "cpu_ms_p90", "step_ms_median", "spare_ms_median", "samples_per_tick")
    med = {f: statistics.median(r[f] for r in runs) for f in fields}  # type: ignore[type-var]
    print(f"median of {repeats}: {med['cpu_ms_median']:.2f} ms per wake-up of a host of {k} "
          f"({med['cpu_ms_median'] / k * 1e3:.1f} us per agent), p90 {med['cpu_ms_p90']:.2f} ms")  # fmt: skip
    write_json(a.out, {"meta": {**run_meta(), "quick": a.quick, "agents": k, "ticks": ticks, "repeats": repeats},
                       "runs": runs, "median": med})  # fmt: skip
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(child_main(sys.argv[2:]))
    sys.exit(main())
