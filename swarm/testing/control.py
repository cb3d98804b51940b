"""What a test does to one agent of its fleet: kill, freeze, thaw, stop and restart it.

`AgentControl` is the base class of `SwarmFleet` (swarm.testing.harness) that holds these methods;
the fleet provides what they build on (its agents' processes, the client it moves off an agent
about to go, starting and waiting). Each signal goes to the agent's process group, by pid, never by
name (`swarm.run.process_groups`). `READY_TIMEOUT_S` is the test kit's default deadline for an agent
to be ready, here and in the harness.
"""

from __future__ import annotations

import signal

from swarm.run.process_groups import signal_group, wait_or_kill
from swarm.testing.agent import AgentProcess, log_tail
from swarm.testing.wait import WaitTimeout

READY_TIMEOUT_S = 60.0  # generous: a busy CI machine (a 3-agent start took over 30 s at load 30 on 2 cores)


class AgentControl:
    """`SwarmFleet`'s methods that act on one agent; only meaningful as a base class of `SwarmFleet`.

    They use the fleet's `agent`, `members`, `start`, `wait_until`, `wait_ready`, `_losing` (move the
    client off an agent about to stop answering) and `_frozen` (the ids of the frozen agents).
    """

    _frozen: set[str]

    def kill(self, agent_id: str) -> None:
        """SIGKILL the agent's process group and reap it: no goodbye, its token expires with its lease."""
        self._losing(agent_id)
        a = self.agent(agent_id)
        signal_group(a.proc, signal.SIGKILL)
        a.proc.wait()

    def freeze(self, agent_id: str) -> None:
        """SIGSTOP the agent's process group: it stops publishing and answering, its sockets stay open."""
        self._losing(agent_id)
        signal_group(self.agent(agent_id).proc, signal.SIGSTOP)
        self._frozen.add(agent_id)

    def thaw(self, agent_id: str) -> None:
        """SIGCONT a frozen agent."""
        signal_group(self.agent(agent_id).proc, signal.SIGCONT)
        self._frozen.discard(agent_id)

    def stop(self, agent_id: str, timeout_s: float = 5.0) -> int:
        """SIGTERM the agent and wait for its clean exit; returns its exit code.

        Raises WaitTimeout (with its log) if it did not exit within `timeout_s` (it is then SIGKILLed).
        """
        a = self.agent(agent_id)
        if a.returncode is not None:
            return a.returncode
        self._losing(agent_id)
        signal_group(a.proc, signal.SIGTERM)
        signal_group(a.proc, signal.SIGCONT)  # a frozen agent must run to handle it
        self._frozen.discard(agent_id)
        if wait_or_kill(a.proc, timeout_s):
            raise WaitTimeout(
                f"{agent_id} did not exit within {timeout_s:g} s of SIGTERM (killed):\n{log_tail(a.log_path)}"
            )
        return a.proc.returncode

    def restart(
        self, agent_id: str, timeout_s: float = READY_TIMEOUT_S, *, at_m: tuple[float, float] | None = None
    ) -> AgentProcess:
        """Start the agent again with the same options; returns the new process.

        Its simulated vehicle starts landed where the agent first started, or at `at_m` (x, y) [m]:
        the vehicle of a process that died does not move back to its start, so a test that kills an
        agent in flight passes where its last state was. Stops it first if it runs (SIGTERM), waits
        until its token is gone, then waits until the new process is a member and flying
        (WaitTimeout if not within `timeout_s`).
        """
        old = self.agent(agent_id)
        if old.returncode is None:
            self.stop(agent_id)
        self.wait_until(lambda: agent_id not in self.members(), timeout_s, f"{agent_id}'s old token to go")
        x0, y0 = at_m if at_m is not None else (old.x0_m, old.y0_m)
        a = self.start(agent_id, x0, y0, old.args, env=old.env, wait=False)
        a.x0_m, a.y0_m = old.x0_m, old.y0_m  # where it first started stays its start
        self.wait_ready([agent_id], timeout_s)
        return a
