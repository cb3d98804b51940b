"""What-if replay: re-fly one agent of a recording against what it heard, with other parameters.

The agent is rebuilt as in the recorded run (its AgentConfig from the scenario the file carries,
or from its first recorded state for a live recording), then flown in simulated time by an
`AgentCore` with a simulated `Quadrotor`. Every tick it receives, as the bus would have delivered
them, the recorded states of the others, the commands for it or the fleet, the obstacles and the
liveliness changes; its own recorded states are left out and replaced by the ones it now
publishes. Nothing depends on the wall clock: the same file and settings give the same path, and
with no setting changed a recording of `swarm sim` gives back the recorded path.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from agents.config import AgentConfig
from agents.core import AgentCore, publication_due
from agents.lockstep import agent_configs
from sim.quadrotor import Quadrotor
from swarm.pso.params import PlannerParams
from swarm.recording import McapSink, Recorder
from swarm.recording.reader import RecordingFile, Sample, to_runlog
from swarm.recording.replay import checked
from swarm.scenario import Scenario
from swarm.scoring.runlog import RunLog
from swarm.wire import keys
from swarm.wire.messages import StateMsg, decode_state, encode, state_on_wire

FIXED = {"id", "fleet", "x0_m", "y0_m"}


class WhatIfError(ValueError):
    """The what-if cannot run: unknown agent, bad setting. The message says which."""


@dataclass
class WhatIfResult:
    """The recorded and the re-flown path of one agent, the files written, a comparison."""

    agent: str
    new_id: str
    settings: dict[str, Any]
    recorded: list[tuple[float, StateMsg]]
    replayed: list[tuple[float, StateMsg]]
    png: Path | None = None
    mcap: Path | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    cell_m: float = 3.0

    def summary(self) -> str:
        """A few lines for the terminal."""
        s = self.stats
        lines = [
            f"what-if {self.agent} with {self.settings or 'no change'}: {len(self.replayed)} states "
            f"(recorded: {len(self.recorded)})",
            f"  closest neighbour: recorded {_fmt(s.get('recorded_min_sep_m'))} m, "
            f"what-if {_fmt(s.get('whatif_min_sep_m'))} m",
            f"  largest gap between the two paths: {_fmt(s.get('max_path_gap_m'))} m",
        ]
        if self.png or self.mcap:
            lines.append(f"  wrote {self.png} and {self.mcap} (the new path as agent {self.new_id})")
        return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def parse_settings(items: list[str]) -> dict[str, Any]:
    """PARAM=VALUE strings -> {param: value} (JSON values: numbers, true/false; else the string)."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name:
            raise WhatIfError(f"--set {item!r}: expected PARAM=VALUE, e.g. dd_ij_m=2.0")
        try:
            out[name.strip()] = json.loads(raw)
        except ValueError:
            out[name.strip()] = raw
    return out


def _apply(cfg: AgentConfig, settings: dict[str, Any]) -> AgentConfig:
    params = {k: v for k, v in settings.items() if k in PlannerParams.model_fields}
    agent = {k: v for k, v in settings.items() if k in AgentConfig.model_fields and k not in FIXED | {"params"}}
    unknown = sorted(set(settings) - set(params) - set(agent))
    if unknown:
        raise WhatIfError(
            f"--set {', '.join(unknown)}: not a planner parameter ({', '.join(PlannerParams.model_fields)}) "
            "nor an agent setting"
        )
    try:
        new_params = PlannerParams.model_validate({**cfg.params.model_dump(), **params})
        return AgentConfig.model_validate({**cfg.model_dump(), **agent, "params": new_params})
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise WhatIfError(f"--set {'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def _config(rf: RecordingFile, agent: str, first: StateMsg) -> tuple[AgentConfig, bool]:
    """The agent's config as it flew, and whether it starts from its first recorded state (mid-air)."""
    md = rf.metadata
    fleet = md.get("fleet", "")
    if "scenario_json" in md:
        scn = Scenario.model_validate_json(md["scenario_json"])
        seed = int(md.get("seed", scn.seed))
        cfgs = {c.id: c for c in agent_configs(scn, seed, fleet=fleet or scn.fleet)}
        if agent not in cfgs:
            raise WhatIfError(f"agent {agent!r} is not in the recorded scenario (agents: {', '.join(cfgs)})")
        cfg = cfgs[agent]
        if md.get("source") in ("launch", "demo"):  # the launcher sends the takeoff itself
            cfg = cfg.model_copy(update={"auto_takeoff": False})
        return cfg, False
    params = json.loads(md["params"]) if "params" in md else {}
    cfg = AgentConfig(
        id=agent, fleet=fleet, x0_m=first.pos_m[0], y0_m=first.pos_m[1], params=PlannerParams(**params),
        auto_takeoff=False, seed=0,
    )  # fmt: skip
    return cfg, True


def what_if(rf: RecordingFile, agent: str, settings: list[str] | dict[str, Any], out: Path | None) -> WhatIfResult:
    """Re-fly `agent` of `rf` with `settings` (PARAM=VALUE); writes PNG and MCAP into `out` unless None."""
    keys.check_name(agent, "agent id")
    sets = parse_settings(settings) if isinstance(settings, list) else dict(settings)
    samples = list(rf.samples())
    t0 = rf.t0_ns
    own = [
        (s, decode_state(s.payload))
        for s in samples
        if s.family == "state" and s.key.endswith(f"/{agent}") and checked(s)
    ]
    if not own:
        raise WhatIfError(f"{rf.path} has no state of agent {agent!r}")
    cfg, mid_air = _config(rf, agent, own[0][1])
    cfg = _apply(cfg, sets)
    core = AgentCore(cfg, Quadrotor(dt_s=cfg.sim_dt_s))
    dt = core.control_dt_s
    start_s = (own[0][0].t_ns - t0) / 1e9 if mid_air else 0.0
    if mid_air:
        core.resume(own[0][1])  # a live recording starts with the fleet in the air
    sim = rf.metadata.get("source") == "sim"
    delay = 0
    if sim and "scenario_json" in rf.metadata:
        delay = max(1, round(Scenario.model_validate_json(rf.metadata["scenario_json"]).delay_s / dt))
        for aid in rf.metadata.get("agents", "").split(","):
            if aid:
                core.peer_joined(aid)  # lockstep's membership, before the first tick

    def due_tick(s: Sample) -> int:
        t = (s.t_ns - t0) / 1e9 - start_s
        k = round(t / dt) if sim else math.ceil(t / dt - 1e-9)
        return k + (delay if s.family == "state" and sim else 0)

    inbox = sorted(
        (
            (due_tick(s), i, s)
            for i, s in enumerate(samples)
            if not (s.key.endswith(f"/{agent}") and s.family in ("state", "alive"))
        ),
        key=lambda e: (e[0], e[1]),
    )
    end_s = (samples[-1].t_ns - t0) / 1e9
    n_ticks = round((end_s - start_s) / dt)
    replayed: list[tuple[float, StateMsg]] = []
    j = 0
    for k in range(n_ticks + 1):
        now = start_s + k * dt
        while j < len(inbox) and inbox[j][0] <= k:
            s = inbox[j][2]
            j += 1
            _deliver(core, s, now, agent)
        core.tick(now)
        if publication_due(k - 1, k, cfg):
            replayed.append((now, state_on_wire(core.state(now))))  # as it would have crossed the wire
    result = WhatIfResult(agent, f"{agent[:25]}-whatif", sets, [((s.t_ns - t0) / 1e9, m) for s, m in own], replayed)
    result.cell_m = cfg.cell_m
    result.stats = _compare(rf, result)
    if out is not None:
        _write(rf, result, out)
    return result


def _deliver(core: AgentCore, s: Sample, now: float, agent: str) -> None:
    if s.family == "state" and s.payload is not None:
        core.handle_state(s.key, s.payload, now, sender_clock=True)  # the recording's one clock
    elif s.family == "alive":
        aid = keys.last_chunk(s.key)
        if s.payload is None:
            core.peer_left(aid, now)
        else:
            core.peer_joined(aid)
    elif s.family == "obstacle":
        core.handle_obstacle(s.key, s.payload, now)
    elif s.family == "cmd" and s.payload is not None:
        _fleet, to, _verb = keys.parse_cmd_key(s.key)
        if to in (None, agent):
            core.handle_command(s.key, s.payload, now)


def _compare(rf: RecordingFile, res: WhatIfResult) -> dict[str, Any]:
    rec, _info = to_runlog(rf)
    others = [a for a in rec.agents if a != res.agent]

    def min_sep(path: list[tuple[float, StateMsg]]) -> float | None:
        best = math.inf
        for t, st in path:
            for a in others:
                ts = rec.t.get(a)
                if not ts or t < ts[0] or t > ts[-1]:
                    continue
                p = np.asarray(rec.pos[a])
                x, y = np.interp(t, ts, p[:, 0]), np.interp(t, ts, p[:, 1])
                best = min(best, math.hypot(st.pos_m[0] - x, st.pos_m[1] - y))
        return round(best, 4) if math.isfinite(best) else None

    rt = [t for t, _ in res.recorded]
    rp = np.array([m.pos_m for _, m in res.recorded])
    gap = 0.0
    for t, st in res.replayed:
        if rt[0] <= t <= rt[-1]:
            gap = max(
                gap, math.hypot(st.pos_m[0] - np.interp(t, rt, rp[:, 0]), st.pos_m[1] - np.interp(t, rt, rp[:, 1]))
            )
    return {
        "recorded_min_sep_m": min_sep(res.recorded),
        "whatif_min_sep_m": min_sep(res.replayed),
        "max_path_gap_m": round(gap, 4),
    }


def _write(rf: RecordingFile, res: WhatIfResult, out: Path) -> None:
    """The recording plus the new path (as agent <id>-whatif): MCAP, and its PNG next to it."""
    from swarm.scoring.plots import plot_run

    out.mkdir(parents=True, exist_ok=True)
    md = {
        **rf.metadata,
        "whatif": json.dumps({"agent": res.agent, "as": res.new_id, "set": res.settings}, sort_keys=True),
    }
    if md.get("agents"):
        md["agents"] = md["agents"] + "," + res.new_id
    res.mcap = out / f"whatif-{res.agent}.mcap"
    t0 = rf.t0_ns
    fleet = md.get("fleet") or keys.parse_state_key(next(s.key for s in rf.samples() if s.family == "state"))[0]
    new = [(round(t * 1e9) + t0, st.model_copy(update={"id": res.new_id})) for t, st in res.replayed]
    rec = Recorder([McapSink(res.mcap, metadata=md)], t0_ns=t0)
    merged = sorted(
        [(s.t_ns, 0, s.key, s.payload) for s in rf.samples()]
        + [
            (t, 1, keys.state_key(fleet, st.id, keys.cell_of(st.pos_m[0], st.pos_m[1], res.cell_m)), encode(st))
            for t, st in new
        ],
        key=lambda e: (e[0], e[1]),
    )
    for t_ns, _o, key, payload in merged:
        rec.wire((t_ns - t0) / 1e9, key, payload)
    for _topic, m in rf.messages({"/swarm/events"}):
        ev = json.loads(m.data)
        rec.event(ev["t_s"], ev)
    rec.close()
    recording, info = to_runlog(rf)
    both = RunLog(agents=[*recording.agents, res.new_id], t=recording.t, pos=recording.pos, ref=recording.ref,
                     events=recording.events, obstacles=recording.obstacles)  # fmt: skip
    for t, st in res.replayed:
        both.add_state(t, st.model_copy(update={"id": res.new_id}))
    res.png = plot_run(
        both, out / f"whatif-{res.agent}.png", title=f"what-if {res.agent} {res.settings or ''}".strip(),
        duration_s=info["duration_s"], dd_ij_m=info["dd_ij_m"], c_m=info["c_m"],
    )  # fmt: skip
