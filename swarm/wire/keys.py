"""The only place where key expressions of the fleet are built and parsed (docs/contract.md, "Names" and "Keys").

Every key lives under ``swarm/<fleet>/`` so that one ACL rule and one subscription cover a fleet.
Names are validated here, before they can reach a key: the Zenoh key-expression characters
``* $ # ? /`` must never appear in a fleet name, agent id or obstacle id.
"""

from __future__ import annotations

import math
import re

NAME_RE = re.compile(r"[a-z0-9][a-z0-9_-]{0,31}")
ROOT = "swarm"
VERBS = ("target", "push", "takeoff", "land", "estop")


class InvalidNameError(ValueError):
    """A fleet name, agent id or obstacle id that the contract refuses."""


def check_name(value: str, what: str = "name") -> str:
    """Return `value` if it matches ``[a-z0-9][a-z0-9_-]{0,31}``, else raise a ValueError saying why."""
    if not isinstance(value, str) or NAME_RE.fullmatch(value) is None:
        raise InvalidNameError(
            f"{what} {value!r} is not valid: use 1-32 characters of a-z, 0-9, '_' or '-', "
            "starting with a letter or digit (e.g. 'uav0')"
        )
    return value


def cell_of(x_m: float, y_m: float, cell_m: float) -> tuple[int, int]:
    """The (cx, cy) cell of a horizontal position: ``floor(x / cell_m)``, ``floor(y / cell_m)``."""
    return math.floor(x_m / cell_m), math.floor(y_m / cell_m)


def fleet_prefix(fleet: str) -> str:
    """``swarm/<fleet>``: the prefix of every key of a fleet (ValueError for a bad name)."""
    return f"{ROOT}/{check_name(fleet, 'fleet')}"


def alive_key(fleet: str, agent_id: str) -> str:
    """The liveliness token of an agent: ``swarm/<fleet>/alive/<id>``."""
    return f"{fleet_prefix(fleet)}/alive/{check_name(agent_id, 'agent id')}"


def alive_selector(fleet: str) -> str:
    """Every liveliness token of the fleet."""
    return f"{fleet_prefix(fleet)}/alive/*"


def state_key(fleet: str, agent_id: str, cell: tuple[int, int]) -> str:
    """An agent's state key: ``swarm/<fleet>/state/<cx>/<cy>/<id>``, in the cell it is in."""
    return f"{fleet_prefix(fleet)}/state/{cell[0]}/{cell[1]}/{check_name(agent_id, 'agent id')}"


def state_selector(fleet: str) -> str:
    """Every agent's state, whatever its cell."""
    return f"{fleet_prefix(fleet)}/state/**"


def state_cell_selector(fleet: str, cell: tuple[int, int]) -> str:
    """Every agent's state in one cell."""
    return f"{fleet_prefix(fleet)}/state/{cell[0]}/{cell[1]}/*"


def fleet_cmd_key(fleet: str, verb: str) -> str:
    """A command to the whole fleet: ``swarm/<fleet>/cmd/<verb>``."""
    return f"{fleet_prefix(fleet)}/cmd/{_verb(verb)}"


def agent_cmd_key(fleet: str, agent_id: str, verb: str) -> str:
    """A command to one agent: ``swarm/<fleet>/agent/<id>/cmd/<verb>``."""
    return f"{fleet_prefix(fleet)}/agent/{check_name(agent_id, 'agent id')}/cmd/{_verb(verb)}"


def fleet_cmd_selector(fleet: str) -> str:
    """Every fleet-wide command."""
    return f"{fleet_prefix(fleet)}/cmd/*"


def agent_cmd_selector(fleet: str, agent_id: str) -> str:
    """Every command addressed to one agent."""
    return f"{fleet_prefix(fleet)}/agent/{check_name(agent_id, 'agent id')}/cmd/*"


def agents_cmd_selector(fleet: str) -> str:
    """Every command addressed to one agent, whichever (the agents of one host share one subscription)."""
    return f"{fleet_prefix(fleet)}/agent/*/cmd/*"


def obstacle_key(fleet: str, oid: str) -> str:
    """An obstacle of the world: ``swarm/<fleet>/obstacle/<oid>``."""
    return f"{fleet_prefix(fleet)}/obstacle/{check_name(oid, 'obstacle id')}"


def fence_key(fleet: str) -> str:
    """The fleet's geofence (since 0.3.0): ``swarm/<fleet>/fence``."""
    return f"{fleet_prefix(fleet)}/fence"


def operator_key(fleet: str, session: str) -> str:
    """An operator tool's heartbeat (since 0.3.0): ``swarm/<fleet>/operator/<session>``."""
    return f"{fleet_prefix(fleet)}/operator/{check_name(session, 'operator session')}"


def operator_selector(fleet: str) -> str:
    """Every operator tool's heartbeat."""
    return f"{fleet_prefix(fleet)}/operator/*"


def is_fence_key(key: str) -> bool:
    """Whether `key` is some fleet's fence key."""
    parts = key.split("/")
    return len(parts) == 3 and parts[0] == ROOT and parts[2] == "fence"


def obstacle_selector(fleet: str) -> str:
    """Every obstacle of the fleet."""
    return f"{fleet_prefix(fleet)}/obstacle/*"


def stats_key(fleet: str, agent_id: str) -> str:
    """An agent's planner and loop statistics (a queryable: docs/contract.md, "Keys" and "Stats reply")."""
    return f"{fleet_prefix(fleet)}/agent/{check_name(agent_id, 'agent id')}/stats"


def stats_selector(fleet: str) -> str:
    """Every agent's statistics."""
    return f"{fleet_prefix(fleet)}/agent/*/stats"


def vehicle_key(fleet: str, agent_id: str) -> str:
    """``swarm/<fleet>/vehicle/<id>``: the telemetry of the autopilot `agent_id` flies (since 0.4.0)."""
    return f"{fleet_prefix(fleet)}/vehicle/{check_name(agent_id, 'agent id')}"


def vehicle_selector(fleet: str) -> str:
    """Every agent's vehicle telemetry."""
    return f"{fleet_prefix(fleet)}/vehicle/*"


def mission_key(fleet: str, agent_id: str) -> str:
    """``swarm/<fleet>/agent/<id>/mission``: the last state of `agent_id` its neighbours remember (docs/network.md)."""
    return f"{fleet_prefix(fleet)}/agent/{check_name(agent_id, 'agent id')}/mission"


def mission_selector(fleet: str) -> str:
    """Every agent's mission key: what each agent's mission queryable is declared on."""
    return f"{fleet_prefix(fleet)}/agent/*/mission"


def mission_answer_key(fleet: str, asked: str, answerer: str) -> str:
    """``swarm/<fleet>/agent/<asked>/mission/<answerer>`` (since 0.4.0): `answerer`'s answer to a restarted `asked`.

    The answerer's id is the key's last chunk, so that access rules bind it to the answerer's certificate.
    """
    return f"{mission_key(fleet, asked)}/{check_name(answerer, 'agent id')}"


def mission_answers_selector(fleet: str, asked: str) -> str:
    """``swarm/<fleet>/agent/<asked>/mission/*``: what a restarted `asked` queries, one answer per answering agent."""
    return f"{mission_key(fleet, asked)}/*"


def mission_answer_queryable(fleet: str, answerer: str) -> str:
    """``swarm/<fleet>/agent/*/mission/<answerer>``: where `answerer` declares its queryable of mission answers."""
    return f"{fleet_prefix(fleet)}/agent/*/mission/{check_name(answerer, 'agent id')}"


def parse_mission_answer_key(key: str, fleet: str) -> tuple[str, str]:
    """``swarm/<fleet>/agent/<asked>/mission/<answerer>`` -> (asked, answerer); ValueError if it is not one."""
    parts = key.split("/")
    if len(parts) != 6 or parts[0] != ROOT or parts[1] != fleet or parts[2] != "agent" or parts[4] != "mission":
        raise ValueError(f"not a mission answer key of fleet {fleet!r}: {key!r}")
    return check_name(parts[3], "agent id"), check_name(parts[5], "agent id")


def _verb(verb: str) -> str:
    if verb not in VERBS:
        raise ValueError(f"unknown command verb {verb!r}: expected one of {', '.join(VERBS)}")
    return verb


def intersects(a: str, b: str) -> bool:
    """Whether key expressions `a` and `b` have a key in common (``*``: one chunk, ``**``: any number).

    The subset of Zenoh's key-expression rules that the fleet's keys use, for transports other
    than Zenoh (the in-memory bus of the tests) and for checks before a reply.
    """
    return _intersects(tuple(a.split("/")), tuple(b.split("/")))


def _intersects(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        return all(c == "**" for c in a + b)
    if a[0] == "**":
        return _intersects(a[1:], b) or _intersects(a, b[1:])
    if b[0] == "**":
        return _intersects(a, b[1:]) or _intersects(a[1:], b)
    return (a[0] == b[0] or "*" in (a[0], b[0])) and _intersects(a[1:], b[1:])


def last_chunk(key: str) -> str:
    """The last chunk of `key` (the agent id of a liveliness or state key)."""
    return key.rsplit("/", 1)[-1]


def parse_state_key(key: str) -> tuple[str, int, int, str]:
    """``swarm/<fleet>/state/<cx>/<cy>/<id>`` -> (fleet, cx, cy, id); ValueError if it is not one."""
    parts = key.split("/")
    if len(parts) != 6 or parts[0] != ROOT or parts[2] != "state":
        raise ValueError(f"not a state key: {key!r}")
    try:
        cx, cy = int(parts[3]), int(parts[4])
    except ValueError:
        raise ValueError(f"state key with a non-integer cell: {key!r}") from None
    return parts[1], cx, cy, parts[5]


def parse_obstacle_key(key: str, fleet: str | None = None) -> str:
    """``swarm/<fleet>/obstacle/<oid>`` -> oid (a valid name); ValueError if it is not one (of `fleet`)."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != "obstacle" or (fleet is not None and parts[1] != fleet):
        where = "" if fleet is None else f" of fleet {fleet!r}"
        raise ValueError(f"not an obstacle key{where}: {key!r}")
    return check_name(parts[3], "obstacle id")


def is_obstacle_key(key: str) -> bool:
    """Whether `key` is in the obstacle space of some fleet (``swarm/<fleet>/obstacle/...``)."""
    parts = key.split("/")
    return len(parts) >= 3 and parts[0] == ROOT and parts[2] == "obstacle"


def parse_cmd_key(key: str) -> tuple[str, str | None, str]:
    """A command key -> (fleet, agent id or None for the whole fleet, verb); ValueError otherwise."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == ROOT and parts[2] == "cmd":
        fleet, agent, verb = parts[1], None, parts[3]
    elif len(parts) == 6 and parts[0] == ROOT and parts[2] == "agent" and parts[4] == "cmd":
        fleet, agent, verb = parts[1], parts[3], parts[5]
    else:
        raise ValueError(f"not a command key: {key!r}")
    if verb not in VERBS:
        raise ValueError(f"unknown command verb {verb!r} in {key!r}")
    return fleet, agent, verb
