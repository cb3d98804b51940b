"""The operator's side of the fleet: `swarm.Fleet`, a Zenoh *client* session and the contract's keys.

    with swarm.Fleet.connect(fleet="demo") as fleet:
        print(fleet.members())
        result = fleet.set_target(1.0, 2.0)        # blocks until every member accepted, or wait_s
        if result.missing: print("did not accept:", result.missing)

Commands are put with BLOCK and INTERACTIVE_HIGH (docs/contract.md, "Keys") and a fresh `cmd_id`, so a
retry is harmless. Acceptance is read from the agents' states (`cmd_id`), as every tool must.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from swarm.bus import CONTROL_QOS, ESTOP_QOS, Entity, Sample, Transport
from swarm.bus.zenoh_bus import ZenohTransport
from swarm.bus.zenoh_config import open_client_session
from swarm.wire import keys
from swarm.wire.messages import (
    CMD_ENCODING,
    FENCE_ENCODING,
    HEARTBEAT_ENCODING,
    OBSTACLE_ENCODING,
    BadMessage,
    CircleObstacleMsg,
    EstopCmd,
    FenceMsg,
    LandCmd,
    PushCmd,
    SegmentObstacleMsg,
    StateMsg,
    StatsMsg,
    TakeoffCmd,
    TargetCmd,
    decode_fence,
    decode_obstacle,
    decode_state,
    decode_stats,
    encode,
    encode_heartbeat,
    parse_state,
)

log = logging.getLogger("swarm.fleet")
Obstacle = CircleObstacleMsg | SegmentObstacleMsg
SETTLE_S = 3.0  # a secure tool's longest wait for its direct links to the whole mesh
# A command's acceptance is read from gets of every state: a thousand agents in busy hosts answer one
# in one to two seconds, so a poll waits up to this per member (and 1 s at least) before it asks again.
POLL_S_PER_MEMBER = 0.003
HEARTBEAT_S = 1.0  # an operator tool's heartbeat period (the agents' link_loss_s is 10 s by default)


@dataclass
class CommandResult:
    """What became of a command: who accepted it (their state shows its cmd_id) and who did not."""

    cmd_id: str
    accepted: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    refused: dict[str, str] = field(default_factory=dict)  # agent -> why (since 0.3.0: e.g. outside the fence)

    @property
    def ok(self) -> bool:
        """Whether every expected member accepted (none refused, none silent)."""
        return not self.missing and not self.refused


class FleetError(RuntimeError):
    """The fleet could not be reached or did not answer; the message says what to do."""


class Fleet:
    """A connection to one fleet; use `Fleet.connect(...)` as a context manager."""

    def __init__(self, session: Transport | zenoh.Session, fleet: str) -> None:
        """Use `session` (a transport, or a Zenoh session that is then wrapped) for fleet `fleet`."""
        self.bus: Transport = ZenohTransport(session) if isinstance(session, zenoh.Session) else session
        self.fleet = keys.check_name(fleet, "fleet")
        self.bad_replies = 0  # replies skipped because they did not validate (each one logged)
        # a test's switch: believe the id a state's payload names, not its key's (the defence off, so that
        # an attack test shows the forgery would show without it); never set outside tests
        self._trust_payload_id = False
        self._subs: list[Entity] = []
        self._beat: tuple[threading.Event, threading.Thread, str] | None = None

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session under the transport (for raw puts; only with a Zenoh transport)."""
        if not isinstance(self.bus, ZenohTransport):
            raise AttributeError("this Fleet runs on a transport without a Zenoh session")
        return self.bus.session

    @classmethod
    def connect(
        cls,
        fleet: str = "demo",
        connect: list[str] | None = None,
        zenoh_config: str | Path | None = None,
        multicast: bool = False,
        keys_dir: str | Path | None = None,
        identity: str = "operator",
        heartbeat: bool = True,
    ) -> Fleet:
        """Open a session to `connect` endpoints (default: the local seed range). Raises FleetError.

        With `keys_dir` (swarm/security) the session is mutual TLS as `identity` of that directory,
        holds the fleet's access rules, and links to every member directly (a secure mesh takes
        commands from no relay): it returns once it is linked to as many agents as they report, or
        after `SETTLE_S`. `heartbeat` (as the operator): `start_heartbeat()`.
        """
        keys.check_name(fleet, "fleet")
        security = None
        if keys_dir is not None:
            from swarm.security import KeysError, node_security

            try:
                security = node_security(keys_dir, identity, fleet)
            except KeysError as exc:
                raise FleetError(str(exc)) from None
        try:
            session = open_client_session(
                connect=connect, multicast=multicast, zenoh_config=zenoh_config, security=security
            )
        except (RuntimeError, ValueError) as exc:
            raise FleetError(str(exc)) from None
        out = cls(session, fleet)
        if security is not None:
            out._settle(SETTLE_S)
        if heartbeat and identity == "operator":
            out.start_heartbeat()
        return out

    def start_heartbeat(self, period_s: float = HEARTBEAT_S) -> None:
        """Put an operator heartbeat every `period_s` until `close()` (which says goodbye: a delete).

        An agent that heard the operator (or any peer) and then hears no one for `link_loss_s` takes
        its link-loss failsafe; an operator who closes the tool is no link loss (docs/contract.md, "Operator").
        """
        if self._beat is not None:
            return
        stop = threading.Event()
        key = keys.operator_key(self.fleet, uuid.uuid4().hex[:12])
        payload = encode_heartbeat()

        def beat() -> None:
            while not stop.is_set():
                try:
                    self.bus.put(key, payload, HEARTBEAT_ENCODING, CONTROL_QOS)
                except Exception:  # the session closing under it
                    return
                stop.wait(period_s)

        thread = threading.Thread(target=beat, name="swarm-operator-heartbeat", daemon=True)
        self._beat = (stop, thread, key)
        thread.start()

    def _settle(self, timeout_s: float) -> None:
        """Wait until this peer sees as many members as any agent it reaches does (or `timeout_s`)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seen = len(self.members(timeout_s=0.5))
            reported = [int(s.get("n_members", 0)) + 1 for s in self.stats(timeout_s=0.5, brief=True).values()]
            if seen >= max(reported, default=0):
                return
            time.sleep(0.05)

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Say goodbye (heartbeat), undeclare subscriptions, then close the session (never hangs at exit)."""
        if self._beat is not None:
            stop, thread, key = self._beat
            stop.set()
            thread.join(timeout=2.0)
            try:
                self.bus.delete(key, CONTROL_QOS)
            except Exception:  # the session may already be closed
                pass
            self._beat = None
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may already be closed
                pass
        self._subs.clear()
        try:
            self.bus.close()
        except Exception:  # "close operation timed out": nothing more to do from here
            pass

    # -- reading -----------------------------------------------------------------------------------
    def _skip(self, what: str, key: str, exc: ValueError) -> None:
        self.bad_replies += 1
        log.warning("skipped a bad %s reply on %s: %s", what, key, exc)

    def members(self, timeout_s: float = 1.0) -> list[str]:
        """Ids of the agents alive now (liveliness tokens), sorted."""
        out: set[str] = set()
        for r in self.bus.liveliness_get(keys.alive_selector(self.fleet), timeout_s=timeout_s).wait():
            try:
                out.add(keys.check_name(keys.last_chunk(r.key), "agent id"))
            except ValueError as exc:  # a token no agent could have declared
                self._skip("liveliness", r.key, exc)
        return sorted(out)

    def states(self, timeout_s: float = 1.0, cell: tuple[int, int] | None = None) -> dict[str, StateMsg]:
        """The current state of every agent (or of the agents in `cell`), by id; bad replies skipped.

        An agent's id is the one of the key its state came on: a reply whose payload names another
        agent (a forgery, or a bug) is skipped, counted in `bad_replies` and logged, like any bad one.
        """
        sel = keys.state_selector(self.fleet) if cell is None else keys.state_cell_selector(self.fleet, cell)
        out: dict[str, StateMsg] = {}
        for r in self.bus.get(sel, timeout_s=timeout_s).wait():
            try:
                msg = self._parse_state(r.key, r.payload or b"")
            except BadMessage as exc:
                self._skip("state", r.key, exc)
                continue
            out[msg.id] = msg
        return dict(sorted(out.items()))

    def _parse_state(self, key: str, payload: bytes) -> StateMsg:
        """`parse_state` of the fleet; BadMessage says why not."""
        if self._trust_payload_id:  # the defence off (tests only): the key's fleet checked, its id not
            if keys.parse_state_key(key)[0] != self.fleet:
                raise BadMessage(f"key is not of fleet {self.fleet!r}")
            return decode_state(payload)
        return parse_state(key, payload, self.fleet)

    def agent_stats(self, timeout_s: float = 1.0, brief: bool = False) -> dict[str, StatsMsg]:
        """Each agent's planner and loop statistics (swarm/<fleet>/agent/<id>/stats), validated, by id.

        `brief`: counters only, without the lists of recent samples (for polling a large fleet). A
        reply that does not validate, or whose id is not the one of its key, is skipped, counted in
        `bad_replies` and logged with the reason.
        """
        out: dict[str, StatsMsg] = {}
        params = "brief" if brief else ""
        for r in self.bus.get(keys.stats_selector(self.fleet), timeout_s=timeout_s, parameters=params).wait():
            try:
                msg = decode_stats(r.payload or b"")
                if r.key != keys.stats_key(self.fleet, msg.id):
                    raise BadMessage(f"id {msg.id!r} does not match the key")
            except BadMessage as exc:
                self._skip("stats", r.key, exc)
                continue
            out[msg.id] = msg
        return dict(sorted(out.items()))

    def stats(self, timeout_s: float = 1.0, brief: bool = False) -> dict[str, dict[str, Any]]:
        """`agent_stats` as plain maps with the wire's field names (what `swarm` prints as JSON)."""
        return {aid: msg.wire() for aid, msg in self.agent_stats(timeout_s, brief).items()}

    def obstacles(self, timeout_s: float = 1.0) -> dict[str, Obstacle]:
        """The obstacles the agents know, by obstacle id."""
        out: dict[str, Obstacle] = {}
        for r in self.bus.get(keys.obstacle_selector(self.fleet), timeout_s=timeout_s).wait():
            try:
                oid = keys.parse_obstacle_key(r.key, self.fleet)
                out[oid] = decode_obstacle(r.payload or b"")
            except ValueError as exc:  # BadMessage included
                self._skip("obstacle", r.key, exc)
        return dict(sorted(out.items()))

    def subscribe(self, callback: Callable[[StateMsg], None]) -> None:
        """Call `callback(state)` for every valid state the fleet publishes (until `close`).

        As in `states`, a state whose payload names another agent than its key is skipped and counted.
        """

        def _on(sample: Sample) -> None:
            try:
                msg = self._parse_state(sample.key, sample.payload or b"")
            except BadMessage as exc:
                self._skip("state", sample.key, exc)
                return
            callback(msg)

        self._subs.append(self.bus.subscribe(keys.state_selector(self.fleet), _on))

    # -- commands ----------------------------------------------------------------------------------
    def _send(self, verb: str, cmd: Any, agent: str | None) -> None:
        key = keys.agent_cmd_key(self.fleet, agent, verb) if agent else keys.fleet_cmd_key(self.fleet, verb)
        self.bus.put(key, encode(cmd), CMD_ENCODING, ESTOP_QOS if verb == "estop" else CONTROL_QOS)

    def _command(self, verb: str, cmd: Any, agent: str | None, wait_s: float) -> CommandResult:
        expected = [agent] if agent else self.members()
        if agent:
            keys.check_name(agent, "agent id")
        self._send(verb, cmd, agent)
        result = CommandResult(cmd.cmd_id)
        if wait_s <= 0:
            return result
        deadline = time.monotonic() + wait_s
        accepted: set[str] = set()
        refused: dict[str, str] = {}
        poll_s = max(1.0, POLL_S_PER_MEMBER * len(expected))
        while True:
            for aid, st in self.states(timeout_s=min(poll_s, max(0.1, deadline - time.monotonic()))).items():
                if st.cmd_id == cmd.cmd_id:
                    accepted.add(aid)
                elif st.refusal is not None and st.refusal.cmd_id == cmd.cmd_id:
                    refused[aid] = st.refusal.reason  # an answer too: no need to wait for it any longer
            if accepted | set(refused) >= set(expected) or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        result.accepted = sorted(accepted)
        result.refused = dict(sorted(refused.items()))
        result.missing = sorted(set(expected) - accepted - set(refused))
        return result

    @staticmethod
    def new_cmd_id() -> str:
        """A fresh command id (16 hex digits): a retried command is recognised by it."""
        return uuid.uuid4().hex[:16]

    def set_target(
        self,
        x_m: float,
        y_m: float,
        *,
        z_m: float | None = None,
        radius_m: float | None = None,
        agent: str | None = None,
        wait_s: float = 3.0,
    ) -> CommandResult:
        """Send a target to the fleet (or one agent); blocks up to `wait_s` for acceptance."""
        cmd = TargetCmd(
            cmd_id=self.new_cmd_id(),
            x_m=float(x_m),
            y_m=float(y_m),
            z_m=None if z_m is None else float(z_m),
            radius_m=None if radius_m is None else float(radius_m),
        )
        return self._command("target", cmd, agent, wait_s)

    def push(
        self,
        agent: str,
        dpos_m: tuple[float, float, float] | None = None,
        dvel_mps: tuple[float, float, float] | None = None,
        wait_s: float = 3.0,
    ) -> CommandResult:
        """Disturb one simulated vehicle at once (paper 4.2)."""
        cmd = PushCmd(
            cmd_id=self.new_cmd_id(),
            dpos_m=None if dpos_m is None else tuple(map(float, dpos_m)),
            dvel_mps=None if dvel_mps is None else tuple(map(float, dvel_mps)),
        )
        return self._command("push", cmd, agent, wait_s)

    def takeoff(self, z_m: float = 1.0, agent: str | None = None, wait_s: float = 3.0) -> CommandResult:
        """Take off to `z_m` (the fleet, or one agent); blocks up to `wait_s` for acceptance."""
        return self._command("takeoff", TakeoffCmd(cmd_id=self.new_cmd_id(), z_m=float(z_m)), agent, wait_s)

    def land(self, agent: str | None = None, wait_s: float = 3.0) -> CommandResult:
        """Land (the fleet, or one agent); blocks up to `wait_s` for acceptance."""
        return self._command("land", LandCmd(cmd_id=self.new_cmd_id()), agent, wait_s)

    def estop(self, agent: str | None = None, wait_s: float = 3.0) -> CommandResult:
        """Emergency stop (the fleet, or one agent): each descends at once and stays down until `takeoff`.

        Sent on its own key at Zenoh's real-time priority, express; blocks up to `wait_s` for acceptance.
        """
        return self._command("estop", EstopCmd(cmd_id=self.new_cmd_id()), agent, wait_s)

    def put_raw(self, key: str, payload: bytes | None) -> None:
        """Put an already encoded command or obstacle on `key` (None: delete), with the contract's QoS.

        Used by `swarm launch` to send a scenario's events exactly as `swarm sim` delivers them.
        """
        if not key.startswith(keys.fleet_prefix(self.fleet) + "/"):
            raise ValueError(f"key {key!r} is not in fleet {self.fleet!r}")
        if payload is None:
            self.bus.delete(key, CONTROL_QOS)
        else:
            enc = OBSTACLE_ENCODING if keys.is_obstacle_key(key) else CMD_ENCODING
            self.bus.put(key, payload, enc, CONTROL_QOS)

    def add_obstacle(self, oid: str, obstacle: Obstacle) -> None:
        """Put an obstacle of the world; every agent keeps it and plans around it when it senses it."""
        self.bus.put(keys.obstacle_key(self.fleet, oid), encode(obstacle), OBSTACLE_ENCODING, CONTROL_QOS)

    def remove_obstacle(self, oid: str) -> None:
        """Delete an obstacle: every agent forgets it."""
        self.bus.delete(keys.obstacle_key(self.fleet, oid), CONTROL_QOS)

    def set_fence(self, polygon_m: Sequence[tuple[float, float]], z_min_m: float = 0.0,
                  z_max_m: float | None = None) -> FenceMsg:  # fmt: skip
        """Put the geofence (validated first: ValueError says why not); every agent keeps inside it."""
        msg = FenceMsg(polygon_m=tuple((float(x), float(y)) for x, y in polygon_m), z_min_m=z_min_m, z_max_m=z_max_m)
        self.bus.put(keys.fence_key(self.fleet), encode(msg), FENCE_ENCODING, CONTROL_QOS)
        return msg

    def clear_fence(self) -> None:
        """Delete the geofence: the agents fly without one."""
        self.bus.delete(keys.fence_key(self.fleet), CONTROL_QOS)

    def fence(self, timeout_s: float = 1.0) -> FenceMsg | None:
        """The fence the agents hold (the first valid answer), or None when they hold none."""
        for r in self.bus.get(keys.fence_key(self.fleet), timeout_s=timeout_s).wait():
            try:
                return decode_fence(r.payload or b"")
            except ValueError as exc:
                self._skip("fence", r.key, exc)
        return None
