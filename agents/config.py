"""One agent's configuration: frozen, validated, loaded from TOML and then command-line overrides."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from swarm.pso.params import PlannerParams
from swarm.wire.keys import check_name

# The defences an attack test may switch off (AgentConfig.inject_weaken, `--inject weaken=A+B`), so that
# the same attack is shown to succeed without its defence and to fail with it. Never for a real flight.
DEFENCES: dict[str, str] = {
    "freshness": "a peer's seq and t_s may run ahead of the receiver's time since its last state (update_slot)",
    "seq_restart": "a peer's seq may go back (a restart) with its clock ahead, with no new token, within its lease",
    "max_message_size": "Zenoh reassembles messages of any size (its 1 GiB default) instead of the fleet's bound",
    "mission_votes": "a restart takes the newest state any one answer hands over, not the one most identities hold",
    "mission_future": "a restart takes a mission answer whose state is stamped far ahead of its own clock",
    "cmd_dedup": "a restarted agent forgets the command ids its mission answers hand over, so a replay is taken",
    "router_only": "a client-mode agent with keys holds no rules: it obeys whatever answers at its router's address",
    "peer_rules": "a peer agent with keys holds no rules: it obeys any certificate of the fleet's CA it links to",
}


class AgentConfig(BaseModel):
    """Everything an agent needs to fly; passed down explicitly, never read from globals."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    id: str = Field(description="agent id, [a-z0-9][a-z0-9_-]{0,31}")
    fleet: str = Field("demo", description="fleet name")
    x0_m: float = Field(0.0, ge=-10_000, le=10_000, allow_inf_nan=False, description="start x [m]")
    y0_m: float = Field(0.0, ge=-10_000, le=10_000, allow_inf_nan=False, description="start y [m]")
    params: PlannerParams = Field(default_factory=PlannerParams)
    control_rate_hz: float = Field(50.0, gt=0, le=500, description="agent loop rate (vehicle + Algorithm 1)")
    sim_dt_s: float = Field(0.002, gt=0, le=0.01, description="vehicle integration step [s]")
    state_rate_hz: float = Field(20.0, gt=0, le=500, description="state publication rate")
    stale_s: float = Field(
        0.5, gt=0, description="a neighbour state received longer ago than this is late (counted in health)"
    )
    keep_s: float = Field(
        3.0,
        gt=0,
        description="a late neighbour is planned with, with its uncertainty, until its state is this old; "
        "then it counts as lost in health (docs/network.md)",
    )
    lost_s: float = Field(
        math.inf,
        gt=0,
        description="a neighbour silent for longer than keep_s, or gone from liveliness after its states stopped, "
        "while it flew within range is still kept clear of, with its growing uncertainty, until it is heard again "
        "or this long: by default until heard again (docs/network.md)",
    )
    peer_speed_mps: float = Field(
        1.2, gt=0, le=100, description="bound of a neighbour's speed, for how far a late one could be [m/s]"
    )
    peer_accel_mps2: float = Field(
        4.0, gt=0, le=1000, description="bound of a neighbour's acceleration, for how far it could deviate [m/s^2]"
    )
    max_transit_s: float = Field(
        1.0, ge=0, le=60, description="bound of a state's measured transit time (sender t_s to receipt) [s]"
    )
    slow_uncertainty_m: float = Field(
        0.6, ge=0, le=100, description="above this uncertainty of a neighbour in range, the agent slows [m]"
    )
    hold_uncertainty_m: float = Field(
        1.5, gt=0, le=100, description="at this uncertainty of a neighbour in range, the agent holds [m]"
    )
    cell_m: float = Field(3.0, gt=0, description="cell size of the state key [m]")
    state_filter: Literal["cells", "all"] = Field(
        "cells", description="hear the 3 x 3 cells around the agent's own (needs cell_m >= range_m), or all states"
    )
    state_delivery: Literal["callback", "tick"] = Field(
        "tick",
        description="how neighbour states reach the planner view: drained once per tick, before it plans "
        "(no thread woken per sample), or by a Python callback thread as they land (the view between ticks "
        "is newer; the planner reads it at the tick either way)",
    )
    state_express: bool = Field(
        True, description="publish states express (lowest latency, docs/contract.md, \"Keys\"); false lets Zenoh batch"
    )
    align_ticks: bool = Field(
        False,
        description="tick on multiples of the period of the wall clock, so the agents of a host publish together "
        "and a receiver takes its neighbours' states in one wake-up",
    )
    tick_phase: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="with align_ticks: tick this fraction of a period after the wall clock's multiples (since "
        "0.4.0; `swarm launch` spreads its hosts of several agents over the period, so that they do not all wake "
        "at once)",
    )
    adaptive_pace: bool = Field(
        True,
        description="while the host cannot keep up (a fifth of the loop's wake-ups late), wake up less often: "
        "down to once per tau, with states at most as often (agents.live.loop.Pace, docs/network.md)",
    )
    pace_wait: float = Field(
        0.25,
        gt=0,
        description="with adaptive_pace, the share of the wall time this process's threads waited for a core "
        "(ready to run, not running) at which its loop paces (it comes back below 0.7 of it, with headroom); "
        "inf: by the loop's own lateness alone",
    )
    pace_load: float = Field(
        math.inf,
        gt=0,
        description="with adaptive_pace, also pace at this 1-minute load average per core of the whole host "
        "(comes back below 0.7 of it); inf (the default): the host's load is not read, other processes "
        "do not slow the fleet",
    )
    route_clear_m: float = Field(
        0.6, ge=0, le=10, allow_inf_nan=False,
        description="a route to the goal keeps this far from every obstacle's surface [m]; 0: no route (the paper's "
        "planner alone, which a wall met face-on traps)",
    )
    estop_descent_mps: float = Field(
        1.5, gt=0, le=5, allow_inf_nan=False, description="descent rate after an emergency stop [m/s]"
    )
    link_loss_s: float = Field(
        10.0, ge=0, le=3600, allow_inf_nan=False,
        description="after hearing peers or the operator, this long without a word: the link-loss failsafe (0: off)",
    )
    link_loss_land_s: float = Field(
        20.0, ge=0, le=3600, allow_inf_nan=False, description="link loss: land this long after it began (hold first)"
    )
    link_loss_action: Literal["hold", "land", "return"] = Field(
        "hold", description="link loss: hold where it is, land at once, or head back to where it took off"
    )
    # The levels are the operator's policy (how much reserve gets a vehicle home across this arena), not
    # a property of the airframe, whose capacity and power are in sim.params.QuadParams.
    battery_start: float = Field(
        1.0, ge=0, le=1, allow_inf_nan=False, description="the simulated vehicle's charge at the start (1: full)"
    )
    battery_warning: float = Field(
        0.3, ge=0, le=1, allow_inf_nan=False, description="below this charge health says the battery is low"
    )
    battery_critical: float = Field(
        0.15, ge=0, le=1, allow_inf_nan=False,
        description="below this charge the battery failsafe: home to where it took off, and land there",
    )
    stats_replies_per_s: float = Field(
        20.0,
        gt=0,
        description="stats queries answered per second at most, in bursts of up to twice as many; the rest get no "
        "reply and are counted (docs/contract.md, \"Limits\"); inf: no bound",
    )
    mission_replies_per_s: float = Field(
        200.0,
        gt=0,
        description="mission queries answered per second at most, in bursts of up to twice as many; the rest get no "
        "reply and are counted (docs/contract.md, \"Limits\"); inf: no bound",
    )
    max_obstacles: int = Field(
        1000, ge=1, description="obstacles the agent keeps at most; a put of one more is refused and counted"
    )
    max_peers: int = Field(
        1000,
        ge=1,
        description="peers in the neighbour table (and states remembered for restarts) at most; a state of one more "
        "is refused and counted, unless a peer that is not a member and has been silent for keep_s gives way",
    )
    vehicle: str = Field(
        "sim",
        description="what the agent flies: sim (the simulated quadrotor) or a MAVLink autopilot, "
        "mavlink:udp://HOST:PORT, mavlink:udpout://HOST:PORT or mavlink:serial:///dev/DEVICE:BAUD (docs/vehicles.md)",
    )
    vehicle_sysid: int = Field(1, ge=1, le=255, description="the MAVLink system id of the agent's autopilot")
    vehicle_origin_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="where the autopilot's local NED origin (its home) is in the fleet's world frame, x, y, z [m]",
    )
    vehicle_heading_deg: float = Field(
        0.0, ge=-360, le=360, allow_inf_nan=False,
        description="the bearing of the fleet's +y axis in the autopilot's local frame, clockwise from its north "
        "[deg]; 0: the fleet's x is east and its y north",
    )
    vehicle_estop: Literal["land", "terminate"] = Field(
        "land",
        description="what an emergency stop asks of a MAVLink autopilot: land at once (MAV_CMD_NAV_LAND) or "
        "terminate the flight (MAV_CMD_DO_FLIGHTTERMINATION: the motors stop, the vehicle falls)",
    )
    takeoff_z_m: float = Field(1.0, gt=0, le=100, description="altitude after takeoff [m]")
    auto_takeoff: bool = Field(True, description="take off at start (else wait for a takeoff command)")
    climb_rate_mps: float = Field(0.8, gt=0, le=5, description="vertical speed of the z reference")
    seed: int | None = Field(None, description="PSO seed (None: from the OS)")
    impair: str = Field(
        "", description="test tool: emulate delay_s, jitter_s and loss on the state receive path (agents/impair.py)"
    )
    inject_fault_after_s: float | None = Field(
        None,
        gt=0,
        description="test tool: raise an unhandled error in the loop this long after the start (the process must "
        "end and withdraw its token)",
    )
    inject_busy: tuple[float, float] | None = Field(
        None,
        description="test tool: (cost_s, until_s): spend cost_s of CPU in every step until until_s after the start, "
        "as on a host that cannot keep up",
    )

    inject_weaken: tuple[str, ...] = Field(
        (),
        description="test tool: the defences (agents.config.DEFENCES) switched off, so that an attack test shows "
        "the attack succeeds without them; never for a real flight",
    )

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        return check_name(v, "agent id")

    @field_validator("inject_weaken")
    @classmethod
    def _weaken(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        unknown = sorted(set(v) - set(DEFENCES))
        if unknown:
            raise ValueError(f"unknown defence(s) {', '.join(unknown)}: known are {', '.join(sorted(DEFENCES))}")
        return tuple(sorted(set(v)))

    def weakened(self, defence: str) -> bool:
        """True when the test tool switched `defence` (a key of DEFENCES) off."""
        assert defence in DEFENCES, defence
        return defence in self.inject_weaken

    @field_validator("impair")
    @classmethod
    def _impair(cls, v: str) -> str:
        from agents.impair import parse_impairment

        return parse_impairment(v).spec()

    @field_validator("vehicle")
    @classmethod
    def _vehicle(cls, v: str) -> str:
        from agents.vehicles.spec import parse_vehicle

        return parse_vehicle(v).text

    @field_validator("vehicle_origin_m")
    @classmethod
    def _origin(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(c) and abs(c) <= 100_000 for c in v):
            raise ValueError(f"vehicle_origin_m = {v} must be 3 finite numbers within 100 km")
        return v

    @field_validator("fleet")
    @classmethod
    def _fleet(cls, v: str) -> str:
        return check_name(v, "fleet")

    @model_validator(mode="after")
    def _battery_levels(self) -> AgentConfig:
        if self.battery_critical > self.battery_warning:
            raise ValueError(f"battery_critical = {self.battery_critical} must not exceed battery_warning")
        return self

    @model_validator(mode="after")
    def _rates(self) -> AgentConfig:
        control_dt = 1.0 / self.control_rate_hz
        if abs(control_dt / self.sim_dt_s - round(control_dt / self.sim_dt_s)) > 1e-6:
            raise ValueError(f"1/control_rate_hz = {control_dt:g} s must be a multiple of sim_dt_s")
        if self.state_filter == "cells" and self.cell_m < self.params.range_m:
            raise ValueError(
                f"cell_m = {self.cell_m:g} m is smaller than range_m = {self.params.range_m:g} m: the 3 x 3 cells "
                "around an agent would not cover its neighbourhood; raise cell_m or use state_filter = 'all'"
            )
        if self.hold_uncertainty_m <= self.slow_uncertainty_m:
            raise ValueError("hold_uncertainty_m must be above slow_uncertainty_m")
        if self.inject_busy is not None and not (self.inject_busy[0] >= 0 and self.inject_busy[1] >= 0):
            raise ValueError(f"inject_busy = {self.inject_busy} must be (cost_s, until_s), both >= 0")
        if self.lost_s < self.keep_s:
            raise ValueError(f"lost_s = {self.lost_s:g} s is shorter than keep_s = {self.keep_s:g} s")
        if self.keep_s < self.stale_s:
            raise ValueError(f"keep_s = {self.keep_s:g} s is shorter than stale_s = {self.stale_s:g} s")
        if self.params.tau_s < control_dt - 1e-12:
            raise ValueError(f"tau_s = {self.params.tau_s:g} s is shorter than the control period {control_dt:g} s")
        return self

    @property
    def hear_m(self) -> float:
        """The radius within which this agent hears every peer while the network works [m].

        With the cell filter that is `cell_m` (the 3 x 3 cells around the agent's own cover at least
        that disk); with every state heard, it is unbounded. A peer that falls silent beyond it has
        left hearing rather than been lost (``NeighbourTable.around``, docs/network.md).
        """
        return self.cell_m if self.state_filter == "cells" else math.inf


def load_agent_config(path: str | Path | None, **overrides: Any) -> AgentConfig:
    """Read an agent TOML file (may be None) and apply non-None `overrides`; errors name file and field."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{p}: {exc}") from None
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return AgentConfig.model_validate(data)
    except ValidationError as exc:
        where = f"{path}: " if path else ""
        msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors(include_url=False))
        raise ValueError(f"{where}{msgs}") from None
