"""The processes of one `swarm launch`: each agent's (or each K agents') command line, the router, start and stop.

Every process runs in its own process group with its own log file (swarm.run.process_groups), so that a
stop reaches its children too and never anything else: SIGINT to each group at once, one shared
grace period, then SIGKILL. `Launch.stop()` is idempotent, so the launcher calls it whatever
happened.
"""

from __future__ import annotations

import json
import logging
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.config import AgentConfig
from swarm.run.process_groups import signal_group, spawn_group, stop_group, wait_or_kill

log = logging.getLogger("swarm.launch")
STOP_GRACE_S = 3.0
ROUTER_IDENTITY = "router"  # the identity a launch's router runs as, in a keys folder that has one


class LaunchError(RuntimeError):
    """The fleet did not come up or an agent died; the message names the agent and shows its log."""


def dump_toml(cfg: AgentConfig) -> str:
    """A TOML rendering of an AgentConfig (flat scalars plus the [params] table)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    data = cfg.model_dump(exclude_none=True)
    params = data.pop("params")
    lines = [f"{k} = {val(v)}" for k, v in data.items()]
    lines += ["", "[params]"] + [f"{k} = {val(v)}" for k, v in params.items()]
    return "\n".join(lines) + "\n"


@dataclass
class LaunchedAgent:
    """One agent of a launch: its configuration, endpoint, log file and the process that runs it."""

    cfg: AgentConfig
    endpoint: str
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None

    def log_tail(self, lines: int = 30) -> str:
        """The last `lines` lines of the agent's log (for an error message)."""
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"


@dataclass
class Launch:
    """Processes of one launch; `stop()` is idempotent and always safe to call."""

    agents: list[LaunchedAgent] = field(default_factory=list)
    router: str | None = None  # endpoint of a router to start, with the agents as its clients
    router_log: Path | None = None
    router_proc: subprocess.Popen[bytes] | None = None
    agents_per_process: int = 1
    start_gap_s: float = 0.0  # between process starts: in a mass start of a mesh, discovery races
    started: int = 0  # agents whose process has been spawned (the first `started` of `agents`)
    keys_dir: Path | None = None  # a fleet's keys (swarm/security): every process over mutual TLS with access control
    operator: str = "operator"  # the launcher's identity in `keys_dir`

    @property
    def entry_points(self) -> list[str]:
        """Where an operator client attaches: the router, or the first agents (the mesh's seeds)."""
        return [self.router] if self.router else [a.endpoint for a in self.agents[:3]]

    def start_router(self) -> None:
        """Start the router the agents are clients of (when the launch has one)."""
        if self.router:
            cmd = [sys.executable, "-m", "swarm.cli", "router", "--listen", self.router, *self._keys_args()]
            cmd += ["--as", ROUTER_IDENTITY] if self.keys_dir else []  # asked for by name, never a default
            self.router_proc = spawn_group(cmd, self.router_log)

    def spawn(self, processes: int) -> int:
        """Start up to `processes` more agent processes; returns how many agents are started in all."""
        k = self.agents_per_process
        for _ in range(processes):
            if self.started >= len(self.agents):
                break
            group = self.agents[self.started : self.started + k]
            cmd = self._agent_cmd(group[0]) if k == 1 else self._host_cmd(group)
            proc = spawn_group(cmd, group[0].log_path)
            for a in group:
                a.proc = proc
            self.started += len(group)
            if self.start_gap_s:
                time.sleep(self.start_gap_s * (0.5 + random.random()))  # jittered, so the starts do not fall in step
        return self.started

    def _keys_args(self) -> list[str]:
        return ["--keys", str(self.keys_dir)] if self.keys_dir else []

    def _link(self, a: LaunchedAgent) -> dict[str, Any]:
        """LinkOptions fields of agent `a`: a client of the router, or a peer listening on its endpoint."""
        sec = {"keys": str(self.keys_dir), "identity": a.cfg.id} if self.keys_dir else {}
        if self.router:
            return {"mode": "client", "connect": [self.router], **sec}
        return {"listen": [a.endpoint], "connect": [s for s in self.entry_points if s != a.endpoint], **sec}

    def _agent_cmd(self, a: LaunchedAgent) -> list[str]:
        """`python -m agents` for one agent, with the link of `_link` as command-line options."""
        cfg_path = a.log_path.with_suffix(".toml")
        cfg_path.write_text(dump_toml(a.cfg))
        cmd = [sys.executable, "-m", "agents", "--id", a.cfg.id, "--fleet", a.cfg.fleet]
        cmd += ["--config", str(cfg_path), "-v", *self._keys_args()]
        link = self._link(a)
        if "mode" in link:
            cmd += ["--mode", link["mode"]]
        for ep in link.get("listen", []):
            cmd += ["--listen", ep]
        for ep in link["connect"]:
            cmd += ["--connect", ep]
        return cmd

    def host_identity(self, group: list[LaunchedAgent]) -> str | None:
        """The roster's host identity that speaks for exactly `group` (behind a router, with keys), or None."""
        if not (self.keys_dir and self.router):
            return None
        from swarm.security import load_roster

        return load_roster(self.keys_dir).host_for([a.cfg.id for a in group])

    def _host_cmd(self, group: list[LaunchedAgent]) -> list[str]:
        """`python -m agents.live.host` for `group`: one session under a host identity when the roster has one."""
        links = [self._link(a) for a in group]
        host = self.host_identity(group)
        if host is not None:  # the agents share one session, as their host
            links = [{**ln, "identity": host} for ln in links]
        spec = {"agents": [{"config": a.cfg.model_dump(), "link": ln} for a, ln in zip(group, links, strict=True)]}
        spec_path = group[0].log_path.with_suffix(".host.json")
        spec_path.write_text(json.dumps(spec, indent=1))
        return [sys.executable, "-m", "agents.live.host", str(spec_path)]

    def processes(self) -> list[tuple[LaunchedAgent, subprocess.Popen[bytes]]]:
        """Each started process once, with the first agent it runs."""
        seen: dict[int, tuple[LaunchedAgent, subprocess.Popen[bytes]]] = {}
        for a in self.agents:
            if a.proc is not None:
                seen.setdefault(a.proc.pid, (a, a.proc))
        return list(seen.values())

    def dead(self) -> list[LaunchedAgent]:
        """The agents whose process has exited."""
        return [a for a, p in self.processes() if p.poll() is not None]

    def check_alive(self, when: str) -> None:
        """LaunchError naming the router, or the first agent whose process exited, and its log; `when`: the stage."""
        if self.router_proc is not None and self.router_proc.poll() is not None:
            raise LaunchError(
                f"the router exited with code {self.router_proc.returncode} {when}; see {self.router_log}"
            )
        dead = self.dead()
        if dead:
            a = dead[0]
            raise LaunchError(
                f"agent {a.cfg.id} exited with code {a.proc.returncode} {when}; its log ({a.log_path}):\n{a.log_tail()}"
            )

    def stop(self) -> None:
        """SIGINT every process group, wait up to STOP_GRACE_S, then SIGKILL what is left."""
        live = [(a, p) for a, p in self.processes() if p.poll() is None]
        for _a, p in live:
            signal_group(p, signal.SIGINT)  # all at once, then one shared grace period
        deadline = time.monotonic() + STOP_GRACE_S
        for a, p in live:
            if wait_or_kill(p, deadline - time.monotonic()):
                log.warning("%s did not stop within %.0f s: killed", a.cfg.id, STOP_GRACE_S)
        if self.router_proc is not None:  # the router goes last
            stop_group(self.router_proc, STOP_GRACE_S)
