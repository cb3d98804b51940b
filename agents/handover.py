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
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.heard import HeardLog
from agents.inbox import PackedState
from swarm.bus import Query, Sample, Transport
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    FENCE_ENCODING,
    MISSION_ENCODING,
    OBSTACLE_ENCODING,
    STATE_ENCODING,
    STATS_ENCODING,
    MissionMsg,
    StateMsg,
    decode_command,
    decode_mission,
    decode_state,
    encode,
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
# A restarted agent's own state, stamped by its own clock before the restart, may be at most this far
# ahead of that clock now (the margin the neighbour table allows a peer's clock too): an answer holding
# one further ahead cannot be genuine and counts for nothing (docs/contract.md, "Commands").
MISSION_AHEAD_S = 2.0
FLEET_IDS_KEPT = 64  # ids of the fleet's recent commands an answer hands over (the window across a restart)
SHOWN_IDS_KEPT = 16  # ids of the commands a peer's states showed, handed over to it at its restart


class MissionMemory:
    """What an agent remembers for its peers' restarts: their newest states and the fleet command in force.

    It remembers at most `limit` peers: when a new one comes to a full memory, the one heard
    longest ago is forgotten. Without the bound, every id ever heard on a state key (anyone's, on
    a fleet without keys) would be kept for good, since only a departure from liveliness forgets one.
    """

    def __init__(self, limit: int = 1000, log: HeardLog | None = None) -> None:
        """Nothing heard, no fleet command yet; `limit` peers remembered at most.

        `log`: the batch's log of the states its agents took (`agents.heard`), folded in before
        anything here is read or changed; None: states come through `heard` alone.
        """
        self.limit = limit
        self._log = log
        self._last: dict[str, StateMsg | PackedState] = {}  # each peer's newest state, kept after it departs
        self._sent: dict[str, float] = {}  # when it was sent, on our clock (received - transit)
        self.fleet_cmd: tuple[str, bytes] | None = None  # (key, payload) of the fleet command in force
        self.fleet_cmd_s = -math.inf  # when it reached us (our clock)
        self._fleet_cmd_id: str | None = None
        self._showed: set[str] = set()  # peers a state of which showed the fleet command in force
        self._departed: dict[str, float] = {}  # departed peer -> when (its last state is forgotten later)
        self.fleet_ids: deque[str] = deque(maxlen=FLEET_IDS_KEPT)  # the fleet commands' ids, pushes too
        self._shown: dict[str, deque[str]] = {}  # peer -> the command ids its states showed, oldest first

    def _fold(self) -> None:
        if self._log is not None:
            self._log.fold()

    @property
    def last_heard(self) -> dict[str, StateMsg | PackedState]:
        """Each peer's newest state, kept after it departs, in the order last heard (the oldest first)."""
        self._fold()
        return self._last

    @property
    def last_heard_sent_s(self) -> dict[str, float]:
        """When each of `last_heard` was sent, on our clock (received - transit)."""
        self._fold()
        return self._sent

    @property
    def shown_ids(self) -> dict[str, deque[str]]:
        """Peer -> the command ids its states showed, oldest first (SHOWN_IDS_KEPT at most)."""
        self._fold()
        return self._shown

    def heard(self, msg: StateMsg, sent_s: float) -> None:
        """A peer's state was accepted; it was sent at `sent_s` (s, our clock)."""
        self._fold()
        self._heard_each([msg], [sent_s])

    def _heard_each(self, msgs: list[StateMsg | PackedState], sent_s: list[float]) -> None:
        """`heard` for each of `msgs` in turn (the log folded already)."""
        last, sent_at, limit = self._last, self._sent, self.limit
        for msg, at in zip(msgs, sent_s, strict=True):
            a = msg.id
            if last.pop(a, None) is None and len(last) >= limit:
                self._forget(next(iter(last)))  # the dict is in the order heard: the oldest first
            last[a] = msg
            sent_at[a] = at
            c = msg.cmd_id
            if c is not None:
                self._shown_one(a, c)

    def _shown_one(self, a: str, c: str) -> None:
        """A state of peer `a` showed command id `c`."""
        shown = self._shown.get(a)
        if shown is None:
            shown = self._shown[a] = deque(maxlen=SHOWN_IDS_KEPT)
        if not shown or shown[-1] != c:
            shown.append(c)
        if c == self._fleet_cmd_id:
            self._showed.add(a)

    def forget(self, agent_id: str) -> None:
        """Forget what was heard of `agent_id` (a full memory, or a stranger the neighbour table let go)."""
        self._fold()
        self._forget(agent_id)

    def _forget(self, agent_id: str) -> None:
        self._last.pop(agent_id, None)
        self._sent.pop(agent_id, None)
        self._shown.pop(agent_id, None)
        self._showed.discard(agent_id)

    def fleet_seen(self, cmd_id: str) -> None:
        """A fleet command (a push too) with a new `cmd_id` came: its id is handed over to restarted agents."""
        self._fold()
        self.fleet_ids.append(cmd_id)

    def fleet_command(self, key: str, payload: bytes, cmd_id: str, now_s: float) -> None:
        """A fleet command (not a push) was taken at `now_s`: it is the one in force, served to joiners."""
        self._fold()  # what was heard before it showed the command in force before it
        self.fleet_cmd, self.fleet_cmd_s, self._fleet_cmd_id = (key, payload), now_s, cmd_id
        self._showed.clear()

    def taken_at_join(self) -> None:
        """The fleet command in force was adopted at a join: issued earlier, so what we hear next follows it."""
        self.fleet_cmd_s = -math.inf

    def departed(self, agent_id: str, now_s: float, members: set[str]) -> None:
        """`agent_id` left at `now_s`; states of peers gone (and not back) for MISSION_KEEP_S are forgotten."""
        self._fold()
        gone_at = self._departed
        gone_at.pop(agent_id, None)  # to the end: in the order they left (the agent's clock never goes back)
        gone_at[agent_id] = now_s
        while (first := next(iter(gone_at))) != agent_id and now_s - gone_at[first] > MISSION_KEEP_S:
            del gone_at[first]  # the longest gone first: a fleet's departures cost one look each, not one per peer gone
            if first not in members:
                self._forget(first)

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
        msg = self.last_heard.get(agent_id)  # the log folded in
        if isinstance(msg, PackedState):  # an agent of our own host: decoded when asked for
            msg = msg.decoded()
        if msg is None or self._fleet_cmd_id is None or msg.cmd_id == self._fleet_cmd_id:
            return msg
        if agent_id in self._showed:
            return msg
        sent_s = self._sent.get(agent_id, -math.inf)
        return msg if sent_s >= self.fleet_cmd_s + CMD_SHOWN_S else None

    def answer_for(self, asked: str, me: str) -> MissionMsg | None:
        """What `me` answers a restarted or late `asked`: its state, the fleet command, the ids; None if nothing."""
        msg = self.mission_of(asked)
        ids = dict.fromkeys([*self.fleet_ids, *self.shown_ids.get(asked, ())])  # in order, once each
        if msg is None and self.fleet_cmd is None and not ids:
            return None
        verb, cmd = (keys.last_chunk(self.fleet_cmd[0]), self.fleet_cmd[1]) if self.fleet_cmd else (None, None)
        state = encode(msg) if msg is not None else None
        return MissionMsg(id=me, state=state, fleet_verb=verb, fleet_cmd=cmd, cmd_ids=tuple(ids))  # type: ignore[arg-type]


def fetch_before_join(
    t: Transport,
    core: AgentCore,
    cfg: AgentConfig,
    state_selectors: list[str],
    on_state: Callable[[Sample], None],
    now: Callable[[], float],
    members: Iterable[str] | None = None,
) -> None:
    """Fetch the obstacle map, the fence, the members, the states on `state_selectors`, then take over a mission.

    `on_state` takes each state reply as the subscription would; `now()` is the agent's clock (s).
    `members`: the members as its host's liveliness subscription already knows them, in place of a
    get of its own (`agents.live.host_members`).
    """
    fleet = cfg.fleet
    # Every get goes out at once (each waits for the slowest member's next tick), then their replies
    # are taken in this order: obstacles, fence, members, states, the mission.
    obstacles = t.get(keys.obstacle_selector(fleet), timeout_s=GET_TIMEOUT_S)
    fence = t.get(keys.fence_key(fleet), timeout_s=GET_TIMEOUT_S)
    alive = None if members is not None else t.liveliness_get(keys.alive_selector(fleet), GET_TIMEOUT_S)
    answers = t.get(keys.mission_answers_selector(fleet, cfg.id), timeout_s=GET_TIMEOUT_S)
    mission = t.get(keys.mission_key(fleet, cfg.id), timeout_s=GET_TIMEOUT_S)  # agents before 0.4.0 answer these
    fleet_cmd = t.get(keys.fleet_cmd_selector(fleet), timeout_s=GET_TIMEOUT_S)
    states = [t.get(sel, timeout_s=GET_TIMEOUT_S) for sel in state_selectors]
    for r in obstacles.wait():
        core.handle_obstacle(r.key, r.payload, now())
    for r in fence.wait():
        core.handle_fence(r.key, r.payload, now())
    if alive is not None:
        members = [keys.last_chunk(r.key) for r in alive.wait()]
    for aid in members or ():
        core.peer_joined(aid)
    for pending in states:
        for r in pending.wait():
            on_state(r)
    adopt_mission(core, cfg.id, mission.wait(), fleet_cmd.wait(), now, answers=answers.wait(), wall_s=time.time())


@dataclass(frozen=True)
class Ballot:
    """One answering identity's answer to a restart: who, its state of us and that state's t_s, its fleet command."""

    voter: str
    t_s: float  # the state's t_s (-inf without a state)
    state: StateMsg | None
    fleet_cmd: tuple[str, bytes] | None  # (key, payload)
    cmd_ids: tuple[str, ...]


def ballots(core: AgentCore, agent_id: str, answers: Iterable[Sample], wall_s: float, now_s: float) -> list[Ballot]:
    """The answers to `agent_id`'s restart, one per answering identity: its newest that holds nothing refused.

    The identity is the answering agent's id, the last chunk of the key the answer came on (with
    keys the access rules let only that agent's certificate answer there); an answer whose payload
    names another, or that holds a state not of `agent_id`, a state stamped more than
    MISSION_AHEAD_S ahead of our wall clock `wall_s`, or a malformed command, is refused and counted (at
    `now_s`, the agent's clock), and
    counts for nothing. The test switch "mission_future" lets a state from the future through.
    """
    cfg, fleet = core.cfg, core.cfg.fleet
    future_ok = cfg.weakened("mission_future")
    best: dict[str, Ballot] = {}
    for key, data in answers:
        try:
            asked, voter = keys.parse_mission_answer_key(key, fleet)
            msg = decode_mission(data or b"")
            if asked != agent_id or msg.id != voter:
                raise ValueError(f"answer of {msg.id!r} about {asked!r} on the key of {voter!r}")
            state = decode_state(msg.state) if msg.state is not None else None
            if state is not None and state.id != agent_id:
                raise ValueError(f"mission answer holds a state of {state.id!r}")
            if state is not None and state.t_s > wall_s + MISSION_AHEAD_S and not future_ok:
                raise ValueError(f"mission answer holds a state {state.t_s - wall_s:.1f} s ahead of our clock")
            fleet_cmd = None
            if msg.fleet_verb is not None and msg.fleet_cmd is not None:
                decode_command(msg.fleet_verb, msg.fleet_cmd)
                fleet_cmd = (keys.fleet_cmd_key(fleet, msg.fleet_verb), msg.fleet_cmd)
        except ValueError as exc:
            core.reject(now_s, key, str(exc))
            continue
        b = Ballot(voter, state.t_s if state else -math.inf, state, fleet_cmd, msg.cmd_ids)
        if b.voter not in best or b.t_s > best[b.voter].t_s:
            best[b.voter] = b
    return list(best.values())
def _most(votes: dict[object, set[str]]) -> object | None:
    """The choice held by strictly more voters than any other; None when two or more share the most."""
    if not votes:
        return None
    ranked = sorted(votes, key=lambda c: len(votes[c]), reverse=True)
    if len(ranked) > 1 and len(votes[ranked[0]]) == len(votes[ranked[1]]):
        return None
    return ranked[0]


def _mission(st: StateMsg) -> tuple[object, ...]:
    """What a restarted agent takes from a state of its own: the command, the target and radius, up or down."""
    return st.cmd_id, st.target_m, st.radius_m, st.mode in ("landing", "landed")


def adopt_mission(
    core: AgentCore,
    agent_id: str,
    replies: list[Sample],
    fleet_cmds: list[Sample],
    now: Callable[[], float],
    *,
    answers: Iterable[Sample] = (),
    wall_s: float | None = None,
) -> None:
    """A restarted or late agent takes over its mission (docs/network.md, docs/contract.md "Commands").

    `answers` are the answers on ``.../agent/<id>/mission/<answerer>``, counted one vote per answering
    identity (`ballots`): the mission of its own state that strictly more identities hold than any
    other (a restart), else the fleet command in force that strictly more hold (a late join, or no
    majority); on a tie nothing of the tied is taken, so one identity never decides against another
    that disagrees. The command ids they hand over are then marked seen (a replay of them does
    nothing). `replies` (states on ``.../agent/<id>/mission``) and `fleet_cmds` (on ``cmd/*``) are
    what agents before 0.4.0 answer: taken only when no answer came, as before (the newest state;
    the fleet command most replies hold). `wall_s`: our wall clock now, against which a state's t_s
    is judged (default: time.time()). A reply that is not what it should be is refused and counted.
    """
    cfg = core.cfg
    got = ballots(core, agent_id, answers, time.time() if wall_s is None else wall_s, now())
    if not got:
        _adopt_legacy(core, agent_id, replies, fleet_cmds, now)
        return
    states: dict[object, set[str]] = {}
    cmds: dict[object, set[str]] = {}
    for b in got:
        if b.state is not None and b.state.cmd_id is not None:
            states.setdefault(_mission(b.state), set()).add(b.voter)
        if b.fleet_cmd is not None:
            cmds.setdefault(b.fleet_cmd, set()).add(b.voter)
    choice, fleet_cmd = _most(states), _most(cmds)
    if states and cfg.weakened("mission_votes"):  # switched off: the newest state handed over decides, as one answer
        choice = _mission(max((b.state for b in got if b.state and b.state.cmd_id), key=lambda m: m.t_s))
    if choice is None and len(states) > 1:
        log.warning("%s: %d answering agents disagree on its mission: none taken", agent_id, len(got))
    adopted = False
    if choice is not None:
        own = max((b.state for b in got if b.state is not None and _mission(b.state) == choice), key=lambda m: m.t_s)
        adopted = core.adopt_mission(own, now())
        if adopted:
            log.info("%s: %d of %d answering agents hold its mission", agent_id, len(states[choice]), len(got))
    if fleet_cmd is not None:
        key, data = fleet_cmd  # type: ignore[misc]
        if not adopted and core.adopt_fleet_command(key, data, now()):
            log.info("%s: adopted the fleet command in force (%s)", agent_id, keys.last_chunk(key))
        elif adopted:  # in force all the same: answered to the next joiner
            core.memory.fleet_command(key, data, decode_command(keys.last_chunk(key), data).cmd_id, now())
            core.memory.taken_at_join()
    if not cfg.weakened("cmd_dedup"):
        core.batch.mark_seen(core.row, [i for b in got for i in b.cmd_ids])


def _adopt_legacy(
    core: AgentCore, agent_id: str, replies: list[Sample], fleet_cmds: list[Sample], now: Callable[[], float]
) -> None:
    """What agents before 0.4.0 answer: the newest state of its own handed back, else the most held fleet command."""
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
    stats: Callable[[bool], bytes],
) -> list[Reply]:
    """Replies to a query of `kind`: on our state key, the obstacles, the fleet command, a mission, stats.

    `own_state` is our state key and the newest payload put on it (None before the first);
    `stats(brief)` packs the stats reply.
    """
    fleet = cfg.fleet
    if kind == "state":  # before the first publication there is no state yet: an empty answer
        key, payload = own_state  # (a queryable left on the cell before, over a host's bound: only if it matches)
        return [(key, payload, STATE_ENCODING)] if payload and keys.intersects(q.key, key) else []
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
    if kind == "mission_answer":  # since 0.4.0: on a key that names us, what we hold for the agent asked about
        parts = q.key.split("/")
        asked = parts[3] if len(parts) == 6 else ""
        if not keys.NAME_RE.fullmatch(asked) or asked == cfg.id:
            return []
        key = keys.mission_answer_key(fleet, asked, cfg.id)
        got = core.memory.answer_for(asked, cfg.id) if keys.intersects(q.key, key) else None
        return [] if got is None else [(key, encode(got), MISSION_ENCODING)]
    if kind == "mission":  # the last state we heard of the agent asked about, unless older than the fleet command
        agent = q.key.split("/")[-2]
        msg = core.memory.mission_of(agent) if keys.NAME_RE.fullmatch(agent) else None
        key = keys.mission_key(fleet, agent) if msg is not None else ""
        return [(key, encode(msg), STATE_ENCODING)] if msg is not None else []
    brief = "brief" in q.parameters  # `...stats?brief`: counters only, no sample lists
    return [(keys.stats_key(fleet, cfg.id), stats(brief), STATS_ENCODING)]
