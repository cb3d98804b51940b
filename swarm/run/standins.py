"""`swarm launch --vehicle mavlink`: one `swarm sitl` stand-in autopilot per agent, the agent flying it over MAVLink.

Agent i (in the scenario's order) gets system id i + 1 and two free loopback ports: the stand-in
sends to the first, where its agent listens (`mavlink:udp://127.0.0.1:P`), and listens on the
second. Its home is under the agent's start, so the autopilot's local frame is the fleet's shifted
there (`vehicle_origin_m` = (x0, y0, 0), heading 0). The stand-ins are started before the agents
(an agent waits for its autopilot's first telemetry) and stopped after them, so that each agent's
last words (Hold) still reach its autopilot. They are started as processes of the command line,
never imported: the launcher stays above the stand-in's layer.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from agents.config import AgentConfig
from swarm.bus.zenoh_config import SEED_HOST, free_ports
from swarm.run.process_groups import spawn_group, stop_groups

MAX_SYSID = 255
STOP_GRACE_S = 5.0


@dataclass
class StandIns:
    """The stand-ins of a launch: the command of each, its log, and its process once started."""

    cmds: list[list[str]]
    logs: list[Path]
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    @classmethod
    def plan(cls, cfgs: list[AgentConfig], logs: Path) -> tuple[StandIns, list[AgentConfig]]:
        """One stand-in per agent of `cfgs`, and the agents' configs that fly them; ValueError beyond 255 agents."""
        if len(cfgs) > MAX_SYSID:
            raise ValueError(f"{len(cfgs)} agents: MAVLink has system ids for {MAX_SYSID} vehicles at most")
        ports = free_ports(2 * len(cfgs))
        cmds, flying = [], []
        for i, cfg in enumerate(cfgs):
            sysid, gcs, own = i + 1, ports[2 * i], ports[2 * i + 1]
            cmds.append([sys.executable, "-m", "swarm.cli", "sitl", "--sysid", str(sysid), "--port", str(gcs),
                         "--listen-port", str(own)])  # fmt: skip
            update = {"vehicle": f"mavlink:udp://{SEED_HOST}:{gcs}", "vehicle_sysid": sysid,
                      "vehicle_origin_m": (cfg.x0_m, cfg.y0_m, 0.0), "vehicle_heading_deg": 0.0}  # fmt: skip
            flying.append(AgentConfig.model_validate({**cfg.model_dump(), **update}))
        return cls(cmds, [logs / f"{c.id}.sitl.log" for c in cfgs]), flying

    def start(self) -> None:
        """Start every stand-in, each in its own process group, logging next to its agent."""
        for cmd, log in zip(self.cmds, self.logs, strict=True):
            self.procs.append(spawn_group(cmd, log))

    def dead(self) -> list[int]:
        """The system ids of the stand-ins that have exited."""
        return [i + 1 for i, p in enumerate(self.procs) if p.poll() is not None]

    def stop(self) -> None:
        """SIGTERM every stand-in's group, one shared grace, then SIGKILL what is left."""
        stop_groups(self.procs, STOP_GRACE_S)
