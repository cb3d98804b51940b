"""Soak: real agent processes for minutes, with random kill -9 + restart and operator commands throughout.

20 agents (`--agents`) behind one `swarm router` on loopback, for `--minutes` (10). Every `--kill-every`
seconds one of the first `--victims` agents (default half), chosen at random, is killed with SIGKILL
and restarted (it must resume the fleet's mission, docs/network.md); the others live the whole run,
so that their memory can be followed over all of it. Every `--cmd-every` seconds the operator sends a
fleet target (a new point, the default formation radius) and waits up to `--wait` s for every live
agent to show its command id.

A restarted agent's simulated vehicle starts (landed) where its last state was (`--resume last`):
the simulated vehicle lives in the agent's process, and a real vehicle whose autonomy restarts does
not go back to its start position. `--resume start` puts it back at its start, where a peer may fly.

Separation: every state the fleet publishes is received (a subscription) and at 10 Hz, throughout
(also while the soak waits for a restart or a command), every flying agent's position 0.3 s ago is
interpolated between its two states that bracket that instant (their own times, one host's clock) and
checked pairwise. Each pair below c is listed with whether each agent planned with the other (its
state's `neighbours`), how long ago each of the two agents was started (for a restarted one: killed,
then started again) and, for a restarted one, since it was flying again (its vehicle takes off where
its last state was), the health in each state ([late, lost, lateness_ms]) and the host's load
average. `--states FILE.jsonl` also keeps every state received, for analysis.

Memory: the RSS of every agent that lives the whole run, of the router and of this process (the
operator) is sampled every `--rss-every` s; the growth is from the first sample after `--warmup` s
(120, at most half the run: imports, JIT caches and Zenoh's buffers fill the first minute) to the
last, and also from the first sample. Writes benchmarks/results/soak.json.

    python benchmarks/soak.py [--minutes 10] [--agents 20] [--victims 10] [--kill-every 5] [--cmd-every 4]
                              [--states FILE.jsonl] [--quick] [--out FILE]

`--quick`: 2 agents for 8 s, one of them killed and restarted once, a command every 3 s, RSS every 2 s
(seconds; its JSON says `"quick": true`).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import random
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

from harness import add_out_option, add_quick_option, run_meta, write_json
from procstat import proc_mem_mib

from swarm.pso.params import PlannerParams
from swarm.testing.harness import SwarmFleet, WaitTimeout


class Proximity:
    """Every state the fleet publishes (a subscription), checked at `rate_hz` for pairs closer than c.

    The check is time-aligned: at each sample, every flying agent's position at one instant,
    `lag_s` before now, is interpolated between the two of its states that bracket that instant
    (their own ``t_s``, one host's wall clock), if they are at most `gap_s` apart. An agent with no
    such pair (killed, restarting, or its states late by more than `lag_s`) is left out of that
    sample and counted in `unplaced`. Comparing newest states instead would mix instants up to a
    publication period or more apart, about 0.3 m at closing speed.
    """

    def __init__(self, c_m: float, t0: float, rate_hz: float = 10.0, lag_s: float = 0.3,
                 gap_s: float = 0.25, log: Path | None = None) -> None:
        self.c_m, self.t0, self.period_s, self.lag_s, self.gap_s = c_m, t0, 1.0 / rate_hz, lag_s, gap_s
        self.history: dict[str, deque] = {}  # id -> (t_s, x, y, flying, neighbours, health) newest last
        self.samples, self.below_c, self.closest, self.unplaced = 0, 0, math.inf, 0
        self.close: list[dict] = []
        self.started: dict[str, float] = {}  # id -> when its current process was started (monotonic)
        self.ready: dict[str, float] = {}  # id -> when its restarted process was flying again (monotonic)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="proximity", daemon=True)
        self._log = None if log is None else open(log, "w")  # noqa: SIM115 (closed in stop)

    def on_state(self, s: object) -> None:
        h = s.health
        health = [h.late, h.lost, round(h.lateness_ms, 1)] if h is not None else []
        row = (s.t_s, s.pos_m[0], s.pos_m[1], s.mode == "flying", s.neighbours, health)
        with self._lock:
            self.history.setdefault(s.id, deque(maxlen=64)).append(row)
            if self._log is not None:
                self._log.write(json.dumps({"id": s.id, "t_s": s.t_s, "pos_m": s.pos_m, "vel_mps": s.vel_mps,
                                            "ref_m": s.ref_m, "mode": s.mode, "nb": s.neighbours,
                                            "health": health, "cmd": s.cmd_id}) + "\n")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        with self._lock:  # the subscription may still deliver a state meanwhile
            log, self._log = self._log, None
        if log is not None:
            log.close()

    def latest_xy(self, aid: str) -> tuple[float, float] | None:
        """The position of the newest state of `aid` heard, if any."""
        with self._lock:
            h = self.history.get(aid)
            return None if not h else (float(h[-1][1]), float(h[-1][2]))

    def _placed(self, at_s: float) -> dict[str, tuple]:
        """Each agent's interpolated (x, y), neighbours and health at `at_s`, where its states allow it."""
        out, unplaced = {}, 0
        with self._lock:
            for a, h in self.history.items():
                if not h or not h[-1][3] or h[-1][0] < at_s - 1.0:
                    continue  # landed, or gone: its newest state is old
                if h[-1][0] < at_s:
                    unplaced += 1  # flying, but nothing heard since that instant
                    continue
                for k in range(len(h) - 1, 0, -1):
                    s0, s1 = h[k - 1], h[k]
                    if s0[0] <= at_s <= s1[0]:
                        if s1[0] - s0[0] <= self.gap_s and s0[3] and s1[3]:
                            w = 0.0 if s1[0] == s0[0] else (at_s - s0[0]) / (s1[0] - s0[0])
                            out[a] = (s0[1] + w * (s1[1] - s0[1]), s0[2] + w * (s1[2] - s0[2]), s1[4], s1[5])
                        break
        self.unplaced += unplaced
        return out

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            at_s = time.time() - self.lag_s
            fly = self._placed(at_s)
            self.samples += 1
            below = False
            for a, b in itertools.combinations(sorted(fly), 2):
                d = math.dist(fly[a][:2], fly[b][:2])
                self.closest = min(self.closest, d)
                if d < self.c_m:
                    below = True
                    t = time.monotonic()
                    self.close.append({"t_s": round(t - self.t0, 1), "wall_s": round(at_s, 2), "pair": [a, b],
                                       "d_m": round(d, 3),
                                       "planned_with": [b in fly[a][2], a in fly[b][2]],
                                       "since_start_s": [round(t - self.started.get(a, self.t0), 1),
                                                         round(t - self.started.get(b, self.t0), 1)],
                                       "since_restart_flying_s": [_since(self.ready, a, t), _since(self.ready, b, t)],
                                       "health": [fly[a][3], fly[b][3]], "load_1m": os.getloadavg()[0]})
            self.below_c += below


def _since(when: dict[str, float], aid: str, t: float) -> float | None:
    return round(t - when[aid], 1) if aid in when else None


def rss_mib(pid: int) -> float | None:
    return proc_mem_mib(pid)[0]


def growth_pct(series: list[tuple[float, float]], from_s: float) -> float | None:
    """RSS growth in % from the first sample at or after `from_s` to the last sample of a series."""
    later = [v for t, v in series if t >= from_s]
    return round(100.0 * (series[-1][1] / later[0] - 1.0), 2) if later and later[0] else None


def median(xs: list[float]) -> float | None:
    xs = sorted(x for x in xs if x is not None)
    return xs[len(xs) // 2] if xs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--victims", type=int, default=None,
                    help="how many of the agents may be killed (default half); the others live the whole run")
    ap.add_argument("--kill-every", type=float, default=5.0, help="seconds between kill -9 + restart")
    ap.add_argument("--cmd-every", type=float, default=4.0, help="seconds between operator commands")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds a command may take to be acknowledged")
    ap.add_argument("--rss-every", type=float, default=30.0, help="seconds between RSS samples")
    ap.add_argument("--warmup", type=float, default=120.0,
                    help="seconds of warm-up before the RSS growth is measured (at most half the run)")
    ap.add_argument("--resume", choices=("last", "start"), default="last",
                    help="where a restarted agent's simulated vehicle resumes: its last state's position, or its start")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", type=Path, default=None, metavar="FILE.jsonl",
                    help="also write every state received, one JSON object per line, for analysis")
    add_quick_option(ap, "2 agents for 8 s, one kill -9 and restart")
    add_out_option(ap, "soak")
    args = ap.parse_args()
    if args.quick:
        args.minutes, args.agents, args.victims = 8 / 60, 2, 1
        args.kill_every, args.cmd_every, args.wait, args.rss_every, args.warmup = 2.0, 3.0, 3.0, 2.0, 2.0
    rng = random.Random(args.seed)
    c_m = PlannerParams().c_m
    n_victims = args.agents // 2 if args.victims is None else max(1, min(args.agents, args.victims))
    run_s = 60.0 * args.minutes
    warmup_s = min(args.warmup, run_s / 2)
    out: dict = {"meta": run_meta(), "quick": args.quick, "agents": args.agents, "minutes": args.minutes,
                 "victims": n_victims, "resume": args.resume}
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp, SwarmFleet(Path(tmp), router=True) as fleet:
        ids = fleet.start_fleet(args.agents, timeout_s=300.0)  # 20 processes importing numba on 2 cores
        victims = ids[:n_victims]
        pids0 = {a: fleet.agent(a).pid for a in ids}
        router_pid = fleet._router.pid if fleet._router is not None else None
        procs = {**{a: p for a, p in pids0.items()}, "router": router_pid, "operator": os.getpid()}
        rss: dict[str, list[tuple[float, float]]] = {k: [] for k in procs}
        t0 = time.monotonic()
        t_end = t0 + run_s
        next_kill = t0 + args.kill_every
        next_cmd = t0
        next_rss = t0
        commands: list[dict] = []
        restarts: list[dict] = []
        prox = Proximity(c_m, t0, log=args.states)
        prox.started = {a: t0 for a in ids}
        fleet.client.subscribe(prox.on_state)
        prox.start()
        target = None
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_rss:
                for k, pid in procs.items():
                    if pid is not None and (k not in pids0 or fleet.agent(k).pid == pid):
                        v = rss_mib(pid)
                        if v is not None:
                            rss[k].append((round(now - t0, 1), v))
                next_rss = now + args.rss_every
            if now >= next_cmd:
                x, y = rng.uniform(-4, 4), rng.uniform(-4, 4)
                res = fleet.client.set_target(x, y, wait_s=args.wait)
                target = (res.cmd_id, x, y)
                commands.append({"t_s": round(now - t0, 1), "ok": res.ok, "missing": res.missing})
                next_cmd = time.monotonic() + args.cmd_every
            if now >= next_kill:
                victim = rng.choice(victims)
                fleet.kill(victim)
                prox.started[victim] = time.monotonic()  # its new process is started from now on
                prox.ready.pop(victim, None)
                at = prox.latest_xy(victim) if args.resume == "last" else None
                try:
                    fleet.restart(victim, timeout_s=60.0, at_m=at)
                    prox.ready[victim] = time.monotonic()
                    st = fleet.wait_until(
                        lambda v=victim: (s := fleet.client.states().get(v)) is not None and s.cmd_id and s,
                        5.0,
                        f"{victim} to adopt a mission",
                    )
                    resumed = target is not None and st.cmd_id == target[0]
                except WaitTimeout:
                    resumed = False
                up, down = prox.ready.get(victim, 0.0), prox.started[victim]
                down_s = up - down if up > down else None  # from the kill until flying again
                restarts.append({"t_s": round(now - t0, 1), "agent": victim, "resumed": resumed,
                                 "down_s": None if down_s is None else round(down_s, 1),
                                 "at_m": None if at is None else [round(at[0], 3), round(at[1], 3)]})
                next_kill = time.monotonic() + args.kill_every
            time.sleep(0.1)
        prox.stop()
        survivors = [a for a in ids if fleet.agent(a).pid == pids0[a]]
    growth = {k: growth_pct(v, warmup_s) for k, v in rss.items() if v}
    growth_all = {k: growth_pct(v, 0.0) for k, v in rss.items() if v}
    agents_growth = [growth[a] for a in survivors if a in growth]
    out |= {
        "commands": len(commands),
        "commands_acknowledged_by_all": sum(c["ok"] for c in commands),
        "restarts": len(restarts),
        "restarts_resumed": sum(r["resumed"] for r in restarts),
        "state_samples": prox.samples,
        "unplaced_agent_samples": prox.unplaced,
        "samples_below_c": prox.below_c,
        "min_separation_m": None if math.isinf(prox.closest) else round(prox.closest, 3),
        "survivors": len(survivors),
        "load_1m_end": round(os.getloadavg()[0], 2),
        "rss_warmup_s": warmup_s,
        "rss_growth_median_pct": median(agents_growth),
        "rss_growth_max_pct": max((g for g in agents_growth if g is not None), default=None),
        "rss_growth_from_start_median_pct": median([growth_all[a] for a in survivors if a in growth_all]),
        "router_rss_growth_pct": growth.get("router"),
        "operator_rss_growth_pct": growth.get("operator"),
        "router_rss_mib": [round(rss["router"][0][1], 1), round(rss["router"][-1][1], 1)] if rss["router"] else None,
        "unacknowledged": [c for c in commands if not c["ok"]],
        "close_approaches": prox.close,
        "restart_log": restarts,
        "rss_mib": {k: [[t, round(v, 2)] for t, v in ser] for k, ser in rss.items()
                    if k in survivors or k in ("router", "operator")},
    }
    for k, v in out.items():
        if k not in ("meta", "unacknowledged", "close_approaches", "restart_log", "rss_mib"):
            print(f"{k:34} {v}")
    for c in prox.close:
        print("below c:", c)
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
