"""Emergency stop: how soon after `Fleet.estop()` does every agent show it, and start to descend?

    python benchmarks/bench_estop.py [--agents 20] [--busy-per-core 2] [--lead 5] [--quick] [--out FILE]

`--agents` (20) agents with the default AgentConfig fly behind one `swarm router` on loopback (as
benchmarks/overload.py starts them: `swarm.testing.SwarmFleet`, every process in its own group,
stopped by pid). Once all hover (flying, vertical speed under 0.05 m/s), an observer (a `Fleet`
client of the router, subscribed to every state) notes the wall clock and sends `Fleet.estop()`
(real-time priority, express). For each agent it then takes

  shown       the first state whose `health.failsafe` is "estop"
  falling     the first state after it whose vertical velocity is downwards (below -0.02 m/s)
  descended   the first state after it whose z is 5 mm or more below the agent's z at the send

and measures each twice: on arrival at the observer (its wall clock minus the send's: what an
operator sees, the state's own publication and transit included) and by the state's own stamp
(`t_s`, the agent's wall clock minus the send's: one host, one clock, so this is the agent's own
reaction without the state's way back). Each is reported as p50, p99 and max over the agents.

Two conditions, one after the other on the same fleet (a takeoff in between): `quiet`, the host as
it is, and `busy`, with `--busy-per-core` (2) busy loops per core started `--lead` s before the
send, as benchmarks/busy_host.py does, so that the agents compete for the cores. Target: every
agent falling within 0.25 s of the send, at p99 on arrival. Writes
benchmarks/results/bench_estop.json (`--out`).

`--quick`: 2 agents, the quiet condition only, and no takeoff after it (seconds: the code path, not the
figures; its JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from harness import Procs, add_out_option, add_quick_option, pct, rnd, run_meta, write_json

from swarm.testing.harness import SwarmFleet
from swarm.wire.messages import StateMsg

TARGET_S = 0.25  # every agent falling within this of the send, at p99 (on arrival)
FALLING_MPS = -0.02  # a vertical velocity below this: its z is falling
DESCENT_M = 0.005  # z this far below its z at the send: descended
HOVER_MPS = 0.05  # at the send, every agent's vertical speed is below this (not still climbing)
BUSY_LOOP = "while True: pass"
FIGURES = ("shown_arrival_s", "shown_stamp_s", "falling_arrival_s", "falling_stamp_s", "descended_arrival_s",
           "descended_stamp_s")


class Observer:
    """Every state the fleet publishes, with its arrival on this host's wall clock."""

    def __init__(self) -> None:
        """Nothing heard yet."""
        self._lock = threading.Lock()
        self.seen: list[tuple[float, StateMsg]] = []

    def __call__(self, msg: StateMsg) -> None:
        """A state arrived (on Zenoh's callback thread)."""
        t = time.time()
        with self._lock:
            self.seen.append((t, msg))

    def since(self, t0: float) -> list[tuple[float, StateMsg]]:
        """The states that arrived from `t0` on (wall clock), in arrival order."""
        with self._lock:
            return [e for e in self.seen if e[0] >= t0]

    def latest(self) -> dict[str, StateMsg]:
        """Each agent's newest state."""
        with self._lock:
            out: dict[str, StateMsg] = {}
            for _t, m in self.seen:
                out[m.id] = m
            return out

    def trim(self) -> None:
        """Forget what was heard (between conditions: memory stays small)."""
        with self._lock:
            self.seen.clear()


def reaction(seen: list[tuple[float, StateMsg]], t_send: float, z0: dict[str, float]) -> dict[str, dict[str, Any]]:
    """Per agent: when its first estop and first descending states arrived and were stamped (s after the send)."""
    out: dict[str, dict[str, Any]] = {a: {} for a in z0}
    for t_arr, m in seen:
        row = out.get(m.id)
        if row is None:
            continue
        estop = m.health is not None and m.health.failsafe == "estop"
        if estop and "shown_arrival_s" not in row:
            row["shown_arrival_s"], row["shown_stamp_s"] = t_arr - t_send, m.t_s - t_send
        if estop and "falling_arrival_s" not in row and m.vel_mps[2] < FALLING_MPS:
            row["falling_arrival_s"], row["falling_stamp_s"] = t_arr - t_send, m.t_s - t_send
        if estop and "descended_arrival_s" not in row and m.pos_m[2] <= z0[m.id] - DESCENT_M:
            row["descended_arrival_s"], row["descended_stamp_s"] = t_arr - t_send, m.t_s - t_send
    return out


def done(per_agent: dict[str, dict[str, Any]]) -> bool:
    """Every agent has shown the stop, started to fall and gone 5 mm down."""
    return all(len(r) == len(FIGURES) for r in per_agent.values())


def summary(per_agent: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """p50, p99 and max of each figure over the agents that reached it (ms), and how many did not."""
    out: dict[str, Any] = {}
    for f in FIGURES:
        xs = [r[f] for r in per_agent.values() if f in r]
        name = f.removesuffix("_s")
        out[name] = {
            "p50_ms": rnd(1e3 * p if (p := pct(xs, 0.5)) is not None else None, 1),
            "p99_ms": rnd(1e3 * p if (p := pct(xs, 0.99)) is not None else None, 1),
            "max_ms": rnd(1e3 * max(xs), 1) if xs else None,
            "missing": len(per_agent) - len(xs),
        }
    return out


def all_flying(obs: Observer, ids: list[str]) -> dict[str, StateMsg] | None:
    """Each agent's newest state, once every one of them hovers at its altitude with no failsafe."""
    st = obs.latest()
    def up(m: StateMsg | None) -> bool:
        still = m is not None and abs(m.vel_mps[2]) < HOVER_MPS
        return still and m.mode == "flying" and m.pos_m[2] > 0.9 and not (m.health and m.health.failsafe)

    return st if all(up(st.get(a)) for a in ids) else None


def wait_until(pred: Any, timeout_s: float, what: str) -> Any:
    """`pred()`'s first truthy answer, polled every 50 ms; TimeoutError at the deadline."""
    deadline = time.monotonic() + timeout_s
    while not (got := pred()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)
    return got


def measure(fleet: SwarmFleet, obs: Observer, ids: list[str], condition: str, args: argparse.Namespace,
            tmp: Path, back_up: bool = True) -> dict[str, Any]:  # fmt: skip
    """One emergency stop of the whole fleet in `condition` ("quiet" or "busy"), then (`back_up`) a takeoff again."""
    procs = Procs(tmp)
    out: dict[str, Any] = {"condition": condition}
    try:
        if condition == "busy":
            n = args.busy_per_core * max(1, len(os.sched_getaffinity(0)))
            for _ in range(n):
                procs.spawn([sys.executable, "-c", BUSY_LOOP], "busy")
            out["busy_loops"] = n
            t_lead = time.monotonic() + args.lead
            wait_until(lambda: time.monotonic() >= t_lead and all_flying(obs, ids), args.lead + 60.0,
                       "the fleet flying beside the busy loops")  # fmt: skip
        states = wait_until(lambda: all_flying(obs, ids), 60.0, "every agent flying")
        z0 = {a: states[a].pos_m[2] for a in ids}
        obs.trim()
        t_send = time.time()
        fleet.client.estop(wait_s=0)
        per_agent: dict[str, dict[str, Any]] = {}

        def reacted() -> bool:
            nonlocal per_agent
            per_agent = reaction(obs.since(t_send), t_send, z0)
            return done(per_agent)

        try:
            wait_until(reacted, 10.0, "every agent to show the stop and descend")  # it lands in about 1 s
        except TimeoutError as exc:
            out["error"] = str(exc)
        out |= summary(per_agent)
        arr = [r["falling_arrival_s"] for r in per_agent.values() if "falling_arrival_s" in r]
        out["target_met"] = len(arr) == len(ids) and (pct(arr, 0.99) or 0.0) <= TARGET_S
        first = ids[0]
        out["trace_first_agent"] = [  # what it published in the first 0.8 s: (stamp ms, z, vz, mode, failsafe)
            (round(1e3 * (m.t_s - t_send), 1), round(m.pos_m[2], 4), round(m.vel_mps[2], 3), m.mode,
             m.health.failsafe if m.health else None)
            for _t, m in obs.since(t_send) if m.id == first and m.t_s - t_send < 0.8
        ]  # fmt: skip
        out["per_agent_ms"] = {a: {k.removesuffix("_s"): round(1e3 * v, 1) for k, v in r.items()}
                               for a, r in sorted(per_agent.items())}  # fmt: skip
    finally:
        procs.close(grace_s=5.0)
    if not back_up:
        return out
    # back up for the next condition: the stop holds until a takeoff
    wait_until(lambda: all(s.mode == "landed" for s in obs.latest().values()), 30.0, "every agent landed")
    fleet.client.takeoff(1.0, wait_s=0)
    wait_until(lambda: all_flying(obs, ids), 60.0, "every agent flying again")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--busy-per-core", type=int, default=2, help="busy loops per core in the busy condition")
    ap.add_argument("--lead", type=float, default=5.0, help="busy loops run this long before the send [s]")
    ap.add_argument("--timeout", type=float, default=180.0, help="for the whole fleet to fly [s]")
    add_quick_option(ap, "2 agents, the quiet condition only")
    add_out_option(ap, "bench_estop")
    args = ap.parse_args()
    if args.quick:
        args.agents = 2
    conditions = ["quiet"] if args.quick else ["quiet", "busy"]
    out: dict[str, Any] = {"meta": run_meta(), "quick": args.quick, "agents": args.agents, "target_s": TARGET_S,
                           "conditions": {}}  # fmt: skip
    with (
        tempfile.TemporaryDirectory(prefix="estop-") as tmp,
        SwarmFleet(Path(tmp) / "fleet", router=True) as fleet,
    ):
        t0 = time.monotonic()
        ids = fleet.start_fleet(args.agents, timeout_s=args.timeout)
        out["all_flying_s"] = round(time.monotonic() - t0, 1)
        obs = Observer()
        fleet.client.subscribe(obs)
        print(f"{len(ids)} agents flying after {out['all_flying_s']} s", flush=True)
        for c in conditions:
            r = measure(fleet, obs, ids, c, args, Path(tmp), back_up=not (args.quick and c == conditions[-1]))
            out["conditions"][c] = r
            print(f"{c}:", flush=True)
            for f in FIGURES:
                s = r[f.removesuffix("_s")]
                print(f"  {f.removesuffix('_s'):22} p50 {s['p50_ms']} ms  p99 {s['p99_ms']} ms  max {s['max_ms']} ms"
                      + (f"  ({s['missing']} missing)" if s["missing"] else ""), flush=True)  # fmt: skip
            print(f"  target (falling within {TARGET_S:g} s at p99, on arrival): "
                  f"{'met' if r['target_met'] else 'NOT met'}", flush=True)  # fmt: skip
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
