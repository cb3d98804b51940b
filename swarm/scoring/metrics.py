"""Metrics of a run (docs/contract.md, "Metrics"), computed from the states the fleet published.

`swarm sim` and `swarm launch` both fill a `RunLog` with the state messages they heard and the
events they sent, so one function scores both. States of different agents arrive at different
instants; they are resampled on a common grid at the state rate (linear interpolation) before
pairwise distances are taken.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from swarm.pso.params import default_radius_m
from swarm.scenario import Scenario
from swarm.scenario.events import FormationRecord, PushRecord, TargetRecord
from swarm.scoring.fence import fence_excursion
from swarm.scoring.pairs import close_pair_stats, pairs_within
from swarm.scoring.runlog import RunLog
from swarm.world.obstacles import Obstacle, edge_distance

SETTLE_TOL_M = 0.15
RECOVER_TOL_M = 0.1
ARRIVE_TOL_M = 0.1  # an agent has arrived when it first comes within this of its own goal
_OWN_GOAL_SHAPES = ("antipodes", "random", "mirror")  # formations whose sites are goals only, not a formation


def _pair_distances(pos: np.ndarray) -> np.ndarray:  # (T, N, 3) -> (T, P) horizontal distances
    n = pos.shape[1]
    iu, ju = np.triu_indices(n, 1)
    d = pos[:, iu, :2] - pos[:, ju, :2]
    return np.hypot(d[..., 0], d[..., 1])


_PAIR_CHUNK = 4_000_000  # pair distances held at once: 1,000 agents stay within ~100 MB


def _pair_stats(pos: np.ndarray, dd_ij_m: float, c_m: float, all_pairs: bool) -> tuple[np.ndarray, float | None, int]:
    """Per time step the worst |d_ij - dd_ij| (if `all_pairs`, else zeros); min separation; samples below c.

    The closest pair and the pairs below c come from a grid of cells (`swarm.scoring.pairs`): only
    pairs within a few metres are looked at, unless no pair ever came that close, when every pair is.
    The worst |d_ij - dd_ij| needs every pair; it is computed a few time steps at a time, so that
    memory stays bounded for a thousand agents.
    """
    t, n = pos.shape[:2]
    form_err = np.zeros(t)
    if n < 2:
        return form_err, None, 0
    cutoff = max(3.0 * c_m, 1.5 * dd_ij_m, 3.0)
    best, below = close_pair_stats(pos, cutoff, c_m)
    min_sep = float(best.min()) if t else math.inf
    violations = int(below.sum())
    if not all_pairs and math.isfinite(min_sep):
        return form_err, min_sep, violations
    min_sep = math.inf
    step = max(1, _PAIR_CHUNK // (n * (n - 1) // 2))
    for k in range(0, t, step):
        d = _pair_distances(pos[k : k + step])
        with np.errstate(invalid="ignore"):
            form_err[k : k + step] = np.abs(d - dd_ij_m).max(axis=1)
        if not np.all(np.isnan(d)):
            min_sep = min(min_sep, float(np.nanmin(d)))
    return form_err, (min_sep if math.isfinite(min_sep) else None), violations


def _phase_errors(
    ev: TargetRecord | FormationRecord, agents: list[str], pos: np.ndarray, all_pairs_err: np.ndarray
) -> tuple:
    """(target error, formation error) per time step of `pos` (T, N, 3) for a target or formation event."""
    n = len(agents)
    if isinstance(ev, FormationRecord):  # each agent to its own site; pairs of neighbouring sites at the pitch
        sites = np.array([ev.sites[a] for a in agents])
        dxy = pos[..., :2] - sites
        tgt_err = np.hypot(dxy[..., 0], dxy[..., 1]).max(axis=1)
        if ev.shape in _OWN_GOAL_SHAPES:  # own goals: no pitch to hold between them
            return tgt_err, np.zeros(len(pos))
        iu, ju = pairs_within(np.ascontiguousarray(sites, dtype=np.float64), 1.01 * ev.pitch_m)
        d = np.hypot(*(pos[:, iu, :2] - pos[:, ju, :2]).transpose(2, 0, 1))
        form_err = np.abs(d - ev.pitch_m).max(axis=1) if len(iu) else np.zeros(len(pos))
        return tgt_err, form_err
    dxy = pos[..., :2] - np.array([ev.x_m, ev.y_m])
    return np.abs(np.hypot(dxy[..., 0], dxy[..., 1]) - _radius(ev, n)).max(axis=1), all_pairs_err


def _radius(ev: TargetRecord, n: int) -> float:
    """A target's dd_ip: as sent, or the agents' own default when the command had none (AgentCore)."""
    return default_radius_m(n) if ev.radius_m is None else ev.radius_m


def phase_events(rec: RunLog) -> list[TargetRecord | FormationRecord]:
    """The events that start a phase, in the recorded order: fleet targets and formations.

    The per-agent targets of a formation, or to one agent, are not phases.
    """
    return [
        e for e in rec.events if (isinstance(e, TargetRecord) and e.agent is None) or isinstance(e, FormationRecord)
    ]


def own_goals(rec: RunLog) -> dict[str, tuple[float, float, float, float]]:
    """Each agent's last goal as (t_s it was sent, x_m, y_m, radius_m).

    Goals come from fleet and own targets and from formation sites; agents that were never given one
    are absent.
    """
    n = len(rec.agents)
    goals: dict[str, tuple[float, float, float, float]] = {}
    for ev in sorted(rec.events, key=lambda e: e.t_s):
        if isinstance(ev, TargetRecord):
            for a in rec.agents if ev.agent is None else [ev.agent]:
                goals[a] = (ev.t_s, ev.x_m, ev.y_m, _radius(ev, n))
        elif isinstance(ev, FormationRecord):
            for a, (x, y) in ev.sites.items():
                goals[a] = (ev.t_s, x, y, 0.0)
    return goals


def _per_agent(rec: RunLog, tg: np.ndarray, pos: np.ndarray) -> tuple[list[dict[str, Any]], int, float | None]:
    """Per-agent arrival rows, the number of agents arrived, and the makespan.

    A row holds the agent's goal, when it first came within ARRIVE_TOL_M of it (s after the goal was
    sent) and where it ended. The makespan is the last arrival after the first goal (s), None unless
    every agent with a goal arrived.
    """
    goals = own_goals(rec)
    rows, arrived, last_t, first_t = [], 0, -math.inf, math.inf
    for j, a in enumerate(rec.agents):
        valid = np.flatnonzero(~np.isnan(pos[:, j, 0]))
        final = [_r(float(v)) for v in pos[valid[-1], j]] if len(valid) else None
        status = rec.last[a].goal_status if a in rec.last else None
        g = goals.get(a)
        if g is None:
            rows.append({"id": a, "goal_m": None, "goal_t_s": None, "arrival_s": None, "final_pos_m": final,
                         "status": status})
            continue
        t0, gx, gy, r = g
        first_t = min(first_t, t0)
        after = tg >= t0 - 1e-9
        with np.errstate(invalid="ignore"):
            err = np.abs(np.hypot(pos[:, j, 0] - gx, pos[:, j, 1] - gy) - r)
        hit = np.flatnonzero(after & (err < ARRIVE_TOL_M))
        arrival = float(tg[hit[0]] - t0) if len(hit) else None
        if arrival is not None:
            arrived += 1
            last_t = max(last_t, tg[hit[0]])
        rows.append({"id": a, "goal_m": [gx, gy], "goal_t_s": _r(t0), "arrival_s": _r(arrival, 3),
                     "final_pos_m": final, "status": status})
    with_goal = len(goals)
    makespan = float(last_t - first_t) if with_goal and arrived == with_goal else None
    return rows, arrived, _r(makespan, 3)


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def compute_metrics(
    rec: RunLog,
    *,
    scenario: str,
    seed: int | None,
    duration_s: float,
    dd_ij_m: float,
    c_m: float,
    dt_s: float = 0.05,
    plan_times_us: list[float] | None = None,
) -> dict[str, Any]:
    """Score a run: per target phase, and over the run (docs/contract.md, "Metrics")."""
    tg, pos, ref = rec.grid(dt_s, duration_s)
    n = len(rec.agents)
    targets = phase_events(rec)
    form_err, min_sep, violations = _pair_stats(pos, dd_ij_m, c_m, any(isinstance(e, TargetRecord) for e in targets))
    phases = []
    for i, ev in enumerate(targets):
        t0 = ev.t_s
        t1 = targets[i + 1].t_s if i + 1 < len(targets) else duration_s
        in_phase = (tg >= t0) & (tg < t1 - 1e-9)
        idx = np.flatnonzero(in_phase)
        tgt_err, phase_form = _phase_errors(ev, rec.agents, pos[idx], form_err[idx])
        err = np.maximum(tgt_err, phase_form)
        bad = np.flatnonzero(~(err < SETTLE_TOL_M))  # NaN counts as not settled
        if len(idx) == 0 or (len(bad) and bad[-1] == len(idx) - 1):
            settle = None
        else:
            settle = float(tg[idx[bad[-1] + 1]] - t0) if len(bad) else 0.0
        if isinstance(ev, FormationRecord):
            where = {"formation": ev.shape, "centre_m": list(ev.centre_m), "pitch_m": ev.pitch_m}
        else:
            where = {"target_m": [ev.x_m, ev.y_m], "radius_m": _radius(ev, n)}
        own = isinstance(ev, FormationRecord) and ev.shape in _OWN_GOAL_SHAPES
        phases.append(
            {
                **where,
                "t_start_s": _r(t0),
                "settle_time_s": _r(settle, 3),
                "formation_error_m": None if own else
                _r(float(phase_form[-1])) if len(idx) and n > 1 else (0.0 if n == 1 else None),
                "target_error_m": _r(float(tgt_err[-1])) if len(idx) else None,
            }
        )

    per_agent, arrived, makespan = _per_agent(rec, tg, pos)
    out: dict[str, Any] = {
        "scenario": scenario,
        "agents": n,
        "seed": seed,
        "duration_s": duration_s,
        "phases": phases,
        "per_agent": per_agent,
        "arrived": arrived,
        "makespan_s": makespan,
        "min_separation_m": _r(min_sep),
        "safety_violations": violations,
        "min_obstacle_clearance_m": _r(_min_clearance(rec, tg, pos)),
        "fence_excursion_m": fence_excursion(rec, tg, pos),
        "pushes": _push_metrics(rec, tg, pos, [e for e in targets if isinstance(e, TargetRecord)], n),
        "plan_time_us": _percentiles(plan_times_us),
        "deadline_misses": sum(m.deadline_misses for m in rec.last.values()),
        "rejected": sum(m.rejected for m in rec.last.values()),
    }
    return out


def score_scenario(rec: RunLog, scn: Scenario, seed: int, plan_times_us: list[float] | None) -> dict[str, Any]:
    """`compute_metrics` with the scenario's own parameters (what `swarm sim` and `swarm launch` report)."""
    return compute_metrics(
        rec,
        scenario=scn.name,
        seed=seed,
        duration_s=scn.duration_s,
        dd_ij_m=scn.params.dd_ij_m,
        c_m=scn.params.c_m,
        dt_s=1.0 / scn.state_rate_hz,
        plan_times_us=plan_times_us,
    )


def _percentiles(xs: list[float] | None) -> dict[str, float] | None:
    if not xs:
        return None
    a = np.asarray(xs)
    return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1)}


def _min_clearance(rec: RunLog, tg: np.ndarray, pos: np.ndarray) -> float | None:
    if not rec.obstacles:
        return None
    best = math.inf
    present: dict[str, Obstacle] = {}
    changes = sorted(rec.obstacles, key=lambda o: o[0])
    ci = 0
    for k, t in enumerate(tg):
        while ci < len(changes) and changes[ci][0] <= t:
            _, oid, obs = changes[ci]
            if obs is None:
                present.pop(oid, None)
            else:
                present[oid] = obs
            ci += 1
        for o in present.values():
            for j in range(pos.shape[1]):
                x, y = pos[k, j, 0], pos[k, j, 1]
                if not math.isnan(x):
                    best = min(best, edge_distance(o, x, y))
    return best if math.isfinite(best) else None


def _push_metrics(
    rec: RunLog, tg: np.ndarray, pos: np.ndarray, targets: list[TargetRecord], n: int
) -> list[dict[str, Any]]:
    """Per push: peak excursion from the pre-push position, and time until the target error is < 0.1 m again."""
    out = []
    events = sorted(rec.events, key=lambda e: e.t_s)
    for ev in (e for e in events if isinstance(e, PushRecord)):
        j = rec.agents.index(ev.agent)
        tp = ev.t_s
        goal = next((t for t in reversed(targets) if t.t_s <= tp), None)
        t_end = next((e.t_s for e in events if e.t_s > tp and isinstance(e, PushRecord | TargetRecord)), tg[-1])
        k0 = max(0, int(np.searchsorted(tg, tp)) - 1)
        win = np.flatnonzero((tg > tp) & (tg < t_end - 1e-9))  # the next event starts a new window
        rec_t = None
        if goal is not None and len(win):
            dxy = pos[win, j, :2] - np.array([goal.x_m, goal.y_m])
            err = np.abs(np.hypot(dxy[:, 0], dxy[:, 1]) - _radius(goal, n))
            bad = np.flatnonzero(~(err < RECOVER_TOL_M))
            if not (len(bad) and bad[-1] == len(win) - 1):
                rec_t = float(tg[win[bad[-1] + 1]] - tp) if len(bad) else float(tg[win[0]] - tp)
        upto = win if rec_t is None else win[tg[win] <= tp + rec_t]
        exc = np.hypot(*(pos[upto, j, :2] - pos[k0, j, :2]).T) if len(upto) else np.array([0.0])
        out.append(
            {
                "agent": ev.agent,
                "t_s": _r(tp),
                "dpos_m": list(ev.dpos_m),
                "dvel_mps": list(ev.dvel_mps),
                "peak_excursion_m": _r(float(np.nanmax(exc))),
                "recovery_time_s": _r(rec_t, 3),
            }
        )
    return out


Recording = RunLog  # the old name of RunLog, still importing (docs/contract.md, "Python API")
