"""Real `swarm agent` processes on loopback, each in its own process group, always cleaned up by pid.

Every fleet is named `t-<random>` and every agent listens on a port the OS says is free, so tests
never hear each other or a user's fleet. Multicast scouting stays off (the agents' default).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pytest

from agents.processes import signal_group, spawn_group, stop_group
from swarm.fleet import Fleet
from swarm.transport import free_port

T = TypeVar("T")


@dataclass
class AgentProc:
    id: str
    endpoint: str
    proc: subprocess.Popen[bytes]
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid


@dataclass
class Swarm:
    """Starts agents of one test fleet and stops all of them, whatever happens."""

    tmp: Path
    fleet: str = field(default_factory=lambda: f"t-{uuid.uuid4().hex[:10]}")
    agents: dict[str, AgentProc] = field(default_factory=dict)  # the latest process of each id
    started: list[AgentProc] = field(default_factory=list)  # every process, for cleanup
    seeds: list[str] = field(default_factory=list)
    _fleet: Fleet | None = None

    def start(
        self,
        agent_id: str,
        x0: float = 0.0,
        y0: float = 0.0,
        *extra: str,
        env: dict[str, str] | None = None,
        client_of: str | None = None,
    ) -> AgentProc:
        """A peer agent on a free port (the first two become the seeds), or a client of a router."""
        cmd = [sys.executable, "-m", "agents", "--id", agent_id, "--fleet", self.fleet, "--x0", str(x0)]
        cmd += ["--y0", str(y0), "-v", *extra]
        if client_of is not None:
            endpoint = client_of
            cmd += ["--mode", "client", "--connect", client_of]
            if not self.seeds:
                self.seeds.append(client_of)  # the test's own client attaches to the router too
        else:
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            cmd += ["--listen", endpoint]
            for s in self.seeds:
                cmd += ["--connect", s]
            if len(self.seeds) < 2:
                self.seeds.append(endpoint)
        log = self.tmp / f"{agent_id}-{len(self.agents)}.log"
        proc = spawn_group(cmd, log, env=env or {})
        a = AgentProc(agent_id, endpoint, proc, log)
        self.agents[agent_id] = a
        self.started.append(a)
        return a

    def client(self) -> Fleet:
        """A Fleet client attached to the first agent, retried while it starts."""
        if self._fleet is None:
            self._fleet = wait_for(lambda: _try_connect(self.fleet, self.seeds[:1]), 30.0, "a client session")
        return self._fleet

    def wait_members(self, ids: set[str], timeout_s: float = 30.0) -> None:
        wait_for(
            lambda: set(self.client().members(timeout_s=0.5)) == ids or None, timeout_s, f"members == {sorted(ids)}"
        )

    def wait_flying(self, ids: set[str], timeout_s: float = 30.0) -> dict[str, Any]:
        def flying() -> dict[str, Any] | None:
            st = self.client().states(timeout_s=0.5)
            return st if ids <= set(st) and all(st[i].mode == "flying" for i in ids) else None

        return wait_for(flying, timeout_s, f"{sorted(ids)} flying")

    def stop(self, a: AgentProc, sig: int = signal.SIGINT, grace_s: float = 5.0) -> None:
        stop_group(a.proc, grace_s, sig)

    def close(self) -> None:
        if self._fleet is not None:
            self._fleet.close()
        for a in self.started:
            signal_group(a.proc, signal.SIGCONT)  # a SIGSTOPped agent must be able to handle SIGINT
            self.stop(a)

    def logs(self) -> str:
        return "\n".join(
            f"----- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in sorted(self.tmp.glob("*.log"))
        )


def _try_connect(fleet: str, seeds: list[str]) -> Fleet | None:
    try:
        return Fleet.connect(fleet=fleet, connect=seeds)
    except Exception:
        return None


def wait_for(pred: Callable[[], T | None], timeout_s: float, what: str, period_s: float = 0.05) -> T:
    """Poll `pred` until it returns something truthy; fail with `what` at the deadline (never sleep-and-hope)."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(period_s)


@pytest.fixture
def swarm(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Swarm]:
    s = Swarm(tmp_path)
    try:
        yield s
    finally:
        s.close()
        if request.node.stash.get(_FAILED, False):
            print(s.logs())


_FAILED = pytest.StashKey[bool]()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    rep = yield
    if rep.when == "call" and rep.failed:
        item.stash[_FAILED] = True
    return rep
