"""Lockstep runs for tests: a scenario flown in this process, as `swarm sim` flies it.

Fast and deterministic (same seed, same metrics), so most behaviour is best tested here and only
what needs real processes and a real network with `swarm_fleet`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.scenario import Scenario, load_scenario
from swarm.scoring.runlog import RunLog


@dataclass
class SimResult:
    """What a lockstep run produced.

    Attributes:
        metrics: the run's metrics, as `swarm sim --json` prints them (docs/contract.md, "Metrics").
        runlog: every state the agents published and every event sent, on the simulated clock
            (`recording` is its old name, still read).
        scenario: the scenario flown (after `agents` was applied).
        seed: the seed flown.
        out: where `swarm sim`'s files were written, or None.
    """

    metrics: dict[str, Any]
    runlog: RunLog
    scenario: Scenario
    seed: int
    out: Path | None = None

    @property
    def recording(self) -> RunLog:
        """The old name of `runlog`."""
        return self.runlog


def as_scenario(scenario: Scenario | str | Path | dict[str, Any]) -> Scenario:
    """A Scenario from a file path, a dict of its fields, or a Scenario; ValueError says what is wrong."""
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, dict):
        from pydantic import ValidationError

        try:
            return Scenario.model_validate(scenario)
        except ValidationError as exc:
            msgs = [
                f"{'.'.join(map(str, e['loc'])) or '(top level)'}: {e['msg']}" for e in exc.errors(include_url=False)
            ]
            raise ValueError("scenario: " + "; ".join(msgs)) from None
    return load_scenario(scenario)


def run_sim(
    scenario: Scenario | str | Path | dict[str, Any],
    *,
    seed: int | None = None,
    agents: int | None = None,
    out: Path | str | None = None,
) -> SimResult:
    """Fly `scenario` lockstep in this process and score it, as `swarm sim` does.

    Args:
        scenario: a scenario file, a dict of its fields, or a `swarm.scenario.Scenario`.
        seed: the seed to fly (default: the scenario's).
        agents: fly this many agents instead (grid or random placement only), like `--agents`.
        out: write `swarm sim`'s outputs there (metrics.json, timing.json, the PNG); `{name}` in it
            is replaced by the scenario's name. None writes nothing.

    Returns:
        The metrics (with the wall-clock plan times, as `swarm sim --json` prints them) and the run log.

    Raises:
        ValueError: a bad scenario, naming the field.
    """
    # The library does not import `agents` at module level (the agent runtime builds on the library,
    # not the reverse). Running a lockstep flight *is* running the agents' cores, so this function
    # imports them when it is called, as the `swarm` CLI does for `swarm sim`: importing
    # swarm.testing stays free of agents/ and of numba.
    from agents.lockstep import agent_configs, run_lockstep

    scn = as_scenario(scenario)
    if agents is not None:
        scn = scn.with_agents(agents)
    seed = scn.seed if seed is None else seed
    agent_configs(scn, seed)  # a bad [agent] table is a ValueError now, not mid-run
    result = run_lockstep(scn, seed=seed)
    out_path = None
    if out is not None:
        from swarm.run.outputs import write_outputs

        out_path = Path(str(out).replace("{name}", scn.name))
        metrics = result.metrics
        write_outputs(
            out_path,
            {**metrics, "plan_time_us": None},
            result.runlog,
            scn,
            extra={"timing.json": {"plan_time_us": metrics["plan_time_us"]}},
        )
    return SimResult(result.metrics, result.runlog, scn, seed, out_path)
