"""A late or restarted agent's handover: what every agent remembers for it, what it fetches, what it is answered.

Every agent keeps a `MissionMemory`: each peer's newest state, also after it departs, and the fleet
command in force, so that a peer which restarts (or joins late) can take its mission back. Before
an agent declares its own queryables and its liveliness token, it asks the fleet for the obstacle
map, the members, its neighbours' states, the last state of its own that a neighbour remembers (a
restart) and the fleet command in force (a late join), docs/network.md. `answer` is the side of
the agents asked, `fetch_before_join` and `adopt_mission` the joiner's. The mission, fleet-command
and state gets go out together and are drained after, so that they cost one round trip between them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from swarm.bus import Query, Sample, Transport
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    FENCE_ENCODING,
    OBSTACLE_ENCODING,
    STATE_ENCODING,
    STATS_ENCODING,
    StateMsg,
    StatsMsg,
    decode_state,
    encode,
    encode_stats,
)

if TYPE_CHECKING:
    from agents.config import AgentConfig
    from agents.core import AgentCore

log = logging.getLogger("swarm.agent")
Reply = tuple[str, bytes, str]  # (key, payload, encoding)
GET_TIMEOUT_S = 1.0
MISSION_KEEP_S = 300.0  # a departed peer's last state is remembered this long, for its restart (docs/network.md)
# A state sent this long after a fleet command reached us shows it if its sender took it: the sender
# takes it at its next tick (0.1 s apart when paced), and may run late.
CMD_SHOWN_S = 0.5


class MissionMemory:
    """What an agent remembers for its peers' restarts: their newest states and the fleet command in force."""

    def __init__(self) -> None:
        """Nothing heard, no fleet command yet."""
        self.last_heard: dict[str, StateMsg] = {}  # each peer's newest state, kept after it departs
        self.last_heard_sent_s: dict[str, float] = {}  # when it was sent, on our clock (received - transit)
        self.fleet_cmd: tuple[str, bytes] | None = None  # (key, payload) of the fleet command in force
        self.fleet_cmd_s = -math.inf  # when it reached us (our clock)
        self._fleet_cmd_id: str | None = None
        self._showed: set[str] = set()  # peers a state of which showed the fleet command in force
        self._departed: dict[str, float] = {}  # departed peer -> when (its last state is forgotten later)

    def heard(self, msg: StateMsg, sent_s: float) -> None:
        """A peer's state was accepted; it was sent at `sent_s` (s, our clock)."""
        self.last_heard[msg.id] = msg
        self.last_heard_sent_s[msg.id] = sent_s
        if msg.cmd_id is not None and msg.cmd_id == self._fleet_cmd_id:
            self._showed.add(msg.id)

    def fleet_command(self, key: str, payload: bytes, cmd_id: str, now_s: float) -> None:
        """A fleet command (not a push) was taken at `now_s`: it is the one in force, served to joiners."""
        self.fleet_cmd, self.fleet_cmd_s, self._fleet_cmd_id = (key, payload), now_s, cmd_id
        self._showed.clear()

    def taken_at_join(self) -> None:
        """The fleet command in force was adopted at a join: issued earlier, so what we hear next follows it."""
        self.fleet_cmd_s = -math.inf

    def departed(self, agent_id: str, now_s: float, members: set[str]) -> None:
        """`agent_id` left at `now_s`; states of peers gone (and not back) for MISSION_KEEP_S are forgotten."""
        self._departed[agent_id] = now_s
        for gone in [a for a, t in self._departed.items() if now_s - t > MISSION_KEEP_S]:
            del self._departed[gone]
            if gone not in members:
                self.last_heard.pop(gone, None)
                self.last_heard_sent_s.pop(gone, None)
                self._showed.discard(gone)

    def mission_of(self, agent_id: str) -> StateMsg | None:
        """The state a restarted `agent_id` takes its mission from: its newest, unless it may predate the command.

        None when that state may predate the fleet command in force: the restarted agent then takes
        that command, which every agent answers with. An agent killed just after a fleet command has
        acknowledged it, but the states showing it may not have gone out; handing back the older
        state would send it to the previous target. So a state that shows another command is handed
        back only if it was sent at least `CMD_SHOWN_S` after the fleet command reached us (its send
        time on our clock: receipt minus the measured transit), or if an earlier state of that agent
        already showed the fleet command: then a command to it alone came after.
        """
        msg = self.last_heard.get(agent_id)
        if msg is None or self._fleet_cmd_id is None or msg.cmd_id == self._fleet_cmd_id:
            return msg
        if agent_id in self._showed:
            return msg
        sent_s = self.last_heard_sent_s.get(agent_id, -math.inf)
        return msg if sent_s >= self.fleet_cmd_s + CMD_SHOWN_S else None


def fetch_before_join(
    t: Transport,
    core: AgentCore,
    cfg: AgentConfig,
    state_selectors: list[str],
    on_state: Callable[[Sample], None],
    now: Callable[[], float],
) -> None:
    """Fetch the obstacle map, the fence, the members, the states on `state_selectors`, then take over a mission.

    `on_state` takes each state reply as the subscription would; `now()` is the agent's clock (s).
    """
    fleet = cfg.fleet
    for r in t.get(keys.obstacle_selector(fleet), timeout_s=GET_TIMEOUT_S).wait():
        core.handle_obstacle(r.key, r.payload, now())
    for r in t.get(keys.fence_key(fleet), timeout_s=GET_TIMEOUT_S).wait():
        core.handle_fence(r.key, r.payload, now())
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
        if core.adopt_fleet_command(key, data, now()):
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
        for oid, obs in core.picture.obstacles.items.items():
            k = keys.obstacle_key(fleet, oid)
            if keys.intersects(q.key, k):
                out.append((k, encode(obs), OBSTACLE_ENCODING))
        return out
    if kind == "fence":  # the fence in force, for a late joiner
        fence = core.batch.fence.msg
        return [] if fence is None else [(keys.fence_key(fleet), encode(fence), FENCE_ENCODING)]
    if kind == "fleet_cmd":  # the fleet command in force, for a late joiner
        last = core.memory.fleet_cmd
        return [(last[0], last[1], CMD_ENCODING)] if last is not None and keys.intersects(q.key, last[0]) else []
    if kind == "mission":  # the last state we heard of the agent asked about, unless older than the fleet command
        agent = q.key.split("/")[-2]
        msg = core.memory.mission_of(agent) if keys.NAME_RE.fullmatch(agent) else None
        key = keys.mission_key(fleet, agent) if msg is not None else ""
        return [(key, encode(msg), STATE_ENCODING)] if msg is not None else []
    brief = "brief" in q.parameters  # `...stats?brief`: counters only, no sample lists
    return [(keys.stats_key(fleet, cfg.id), encode_stats(stats(brief)), STATS_ENCODING)]
