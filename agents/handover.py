"""A late or restarted agent's handover: what it fetches before it joins, and what the others answer.

Before an agent declares its own queryables and its liveliness token, it asks the fleet for the
obstacle map, the members, its neighbours' states, the last state of its own that a neighbour
remembers (a restart) and the fleet command in force (a late join), docs/network.md. Every running
agent answers those queries from its `AgentCore`: `answer` is that side, `fetch_before_join` and
`adopt_mission` the joiner's. The mission, fleet-command and state gets go out together and are
drained after, so that they cost one round trip between them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from agents.config import AgentConfig
from agents.core import AgentCore
from swarm.bus import Query, Sample, Transport
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    OBSTACLE_ENCODING,
    STATE_ENCODING,
    STATS_ENCODING,
    StateMsg,
    StatsMsg,
    decode_state,
    encode,
    encode_stats,
)

log = logging.getLogger("swarm.agent")
Reply = tuple[str, bytes, str]  # (key, payload, encoding)
GET_TIMEOUT_S = 1.0


def fetch_before_join(
    t: Transport,
    core: AgentCore,
    cfg: AgentConfig,
    state_selectors: list[str],
    on_state: Callable[[Sample], None],
    now: Callable[[], float],
) -> None:
    """Fetch the obstacle map, the members, the states on `state_selectors`, then take over a mission.

    `on_state` takes each state reply as the subscription would; `now()` is the agent's clock (s).
    """
    fleet = cfg.fleet
    for r in t.get(keys.obstacle_selector(fleet), timeout_s=GET_TIMEOUT_S).wait():
        core.handle_obstacle(r.key, r.payload, now())
    for r in t.liveliness_get(keys.alive_selector(fleet), timeout_s=GET_TIMEOUT_S).wait():
        core.peer_joined(keys.last_chunk(r.key))
    mission = t.get(keys.mission_key(fleet, cfg.id), timeout_s=GET_TIMEOUT_S)
    fleet_cmd = t.get(keys.fleet_cmd_selector(fleet), timeout_s=GET_TIMEOUT_S)
    for pending in [t.get(sel, timeout_s=GET_TIMEOUT_S) for sel in state_selectors]:
        for r in pending.wait():
            on_state(r)
    adopt_mission(core, cfg.id, mission.wait(), fleet_cmd.wait(), now)


def adopt_mission(
    core: AgentCore, agent_id: str, replies: list[Sample], fleet_cmds: list[Sample], now: Callable[[], float]
) -> None:
    """A restarted or late agent takes over its mission (docs/network.md).

    The newest state of its own that a neighbour remembers (a restart), else the fleet command in
    force that the others answer with (a late join): the one most of them hold, the newest on a tie.
    A reply that is not a state is refused and counted.
    """
    own: list[StateMsg] = []
    for key, data in replies:
        try:
            msg = decode_state(data or b"")
        except ValueError as exc:
            core.reject(now(), key, str(exc))
            continue
        if msg.id == agent_id:
            own.append(msg)
    if own and core.adopt_mission(max(own, key=lambda m: m.t_s), now()):
        return
    votes: dict[tuple[str, bytes], int] = {}
    for key, data in fleet_cmds:
        if data:
            votes[(key, data)] = votes.get((key, data), 0) + 1
    if votes:
        key, data = max(votes, key=lambda kd: votes[kd])
        core.handle_command(key, data, now())
        core.last_fleet_cmd_s = -math.inf  # taken at the join, issued earlier: the states we hear show what followed
        if core.cmd_id is not None:
            log.info("%s: adopted the fleet command in force (%s)", agent_id, keys.last_chunk(key))


def answer(
    kind: str,
    q: Query,
    core: AgentCore,
    cfg: AgentConfig,
    own_state: tuple[str, bytes | None],
    stats: Callable[[bool], StatsMsg],
) -> list[Reply]:
    """Replies to a query of `kind`: on our state key, the obstacles, the fleet command, a mission, stats.

    `own_state` is our state key and the newest payload put on it (None before the first);
    `stats(brief)` makes the stats reply.
    """
    fleet = cfg.fleet
    if kind == "state":  # before the first publication there is no state yet: an empty answer
        key, payload = own_state
        return [(key, payload, STATE_ENCODING)] if payload else []
    if kind == "obstacle":
        out = []
        for oid, obs in core.obstacles.items.items():
            k = keys.obstacle_key(fleet, oid)
            if keys.intersects(q.key, k):
                out.append((k, encode(obs), OBSTACLE_ENCODING))
        return out
    if kind == "fleet_cmd":  # the fleet command in force, for a late joiner
        last = core.last_fleet_cmd
        return [(last[0], last[1], CMD_ENCODING)] if last is not None and keys.intersects(q.key, last[0]) else []
    if kind == "mission":  # the last state we heard of the agent asked about, unless older than the fleet command
        agent = q.key.split("/")[-2]
        msg = core.mission_of(agent) if keys.NAME_RE.fullmatch(agent) else None
        key = keys.mission_key(fleet, agent) if msg is not None else ""
        return [(key, encode(msg), STATE_ENCODING)] if msg is not None else []
    brief = "brief" in q.parameters  # `...stats?brief`: counters only, no sample lists
    return [(keys.stats_key(fleet, cfg.id), encode_stats(stats(brief)), STATS_ENCODING)]
