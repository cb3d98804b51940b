"""The pytest plugin of zenoh-swarm: the `swarm_fleet` and `swarm_sim` fixtures.

Installed with the package as a `pytest11` entry point named `swarm`, so it is loaded in every
pytest run of the environment (`-p no:swarm` turns it off; with PYTEST_DISABLE_PLUGIN_AUTOLOAD set,
`-p swarm.testing.plugin` turns it on). Loading it must cost nothing: this module imports only the
standard library and pytest, and the harness (zenoh, numpy, pydantic) is imported inside the fixtures.

Every fleet a test starts is stopped when the test ends, passed, failed or interrupted: the
fixture's finalizer stops it, pytest runs finalizers after a Ctrl-C too, and while a fleet runs a
SIGTERM to pytest (a cancelled CI job) is turned into KeyboardInterrupt so that they run then as
well. A failing test's report gets the tail of every log of its fleets, one section per process.

Under pytest-xdist, each worker picks free ports from a slice of its own (SWARM_PORT_SLICE, see
`swarm.bus.zenoh_config.port_range`), it and every process it starts: two workers starting fleets
at the same moment never give two agents the same port.
"""

from __future__ import annotations

import atexit
import os
import re
import signal
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from swarm.testing.harness import SwarmFleet
    from swarm.testing.sim import SimResult

_FLEETS = pytest.StashKey[list["SwarmFleet"]]()
_live: list[SwarmFleet] = []  # every fleet not closed yet, in this process
_previous_sigterm: Any = None


def _on_sigterm(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt("SIGTERM while swarm fleets were running")


def _watch_sigterm() -> None:
    """While a fleet runs, SIGTERM ends the session through KeyboardInterrupt (finalizers run)."""
    global _previous_sigterm
    if _previous_sigterm is not None or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:  # never replace a handler someone else set
        _previous_sigterm = signal.signal(signal.SIGTERM, _on_sigterm)


def _unwatch_sigterm() -> None:
    global _previous_sigterm
    if _previous_sigterm is not None and not _live and threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, _previous_sigterm)
        _previous_sigterm = None


def _close(fl: SwarmFleet) -> None:
    fl.close()  # if this is interrupted (a second Ctrl-C), the fleet stays in _live for _close_all
    if fl in _live:
        _live.remove(fl)
    _unwatch_sigterm()


@atexit.register
def _close_all() -> None:
    """Last resort if the interpreter exits with fleets still open (pytest.exit, an internal error)."""
    for fl in list(_live):
        _close(fl)


def pytest_configure(config: pytest.Config) -> None:
    """In a pytest-xdist worker `gwK` of N: ports from slice K of N, unless a slice is set already."""
    worker = re.fullmatch(r"gw(\d+)", os.environ.get("PYTEST_XDIST_WORKER", ""))
    count = os.environ.get("PYTEST_XDIST_WORKER_COUNT", "")
    if worker and count.isdigit() and int(count) > 1 and not os.environ.get("SWARM_PORT_SLICE"):
        os.environ["SWARM_PORT_SLICE"] = f"{int(worker.group(1)) % int(count)}/{count}"


@pytest.fixture
def swarm_fleet(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., SwarmFleet]]:
    """A factory of real fleets: `swarm_fleet(n=3, positions=None, agent_args=(), router=False, config=None)`.

    Each call starts `n` agent processes (`uav0`...) in a new fleet with a unique name, on free
    loopback ports (with `router=True`: a `swarm router` and the agents as its clients), waits
    until every agent is a member and flying, and returns its `swarm.testing.SwarmFleet` handle.
    `positions`: (x, y) start positions in metres (default `safe_spread(n)`); `agent_args`: more
    `swarm agent` options for every agent; `config`: an agent TOML file or a dict of AgentConfig
    fields (`{"params": {"dd_ij_m": 1.5}}`). `ready_timeout_s` (default 60) bounds the wait.

    Every process is stopped at the end of the test, whatever its outcome; logs are kept in
    `tmp_path/fleet-<k>/`, and their tails are attached to the report of a failing test.
    """
    from swarm.testing.harness import READY_TIMEOUT_S, SwarmFleet

    made: list[SwarmFleet] = []
    request.node.stash[_FLEETS] = made

    def factory(
        n: int = 3,
        positions: Sequence[tuple[float, float]] | None = None,
        agent_args: Sequence[str] = (),
        router: bool = False,
        config: Mapping[str, Any] | str | Path | None = None,
        *,
        ready_timeout_s: float = READY_TIMEOUT_S,
    ) -> SwarmFleet:
        fl = SwarmFleet(tmp_path / f"fleet-{len(made)}", router=router, config=config, agent_args=agent_args)
        made.append(fl)  # registered before it starts anything, so that it is always closed
        _live.append(fl)
        _watch_sigterm()
        fl.start_fleet(n, positions, timeout_s=ready_timeout_s)
        return fl

    try:
        yield factory
    finally:
        errors = []
        for fl in made:  # every fleet is stopped, even if stopping one of them failed
            try:
                _close(fl)
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]


@pytest.fixture
def swarm_sim(tmp_path: Path) -> Callable[..., SimResult]:
    """Run a scenario lockstep in this process, as `swarm sim` does.

    `swarm_sim(scenario, seed=None, agents=None, write=False)` returns a `swarm.testing.SimResult`
    (metrics, recording, scenario).

    `scenario`: a scenario file, a `swarm.scenario.Scenario`, or a dict of its fields. With `write`,
    `swarm sim`'s outputs (metrics.json, timing.json, the PNG) go to `tmp_path/sim-<name>/`.
    """
    from swarm.testing.sim import run_sim

    def sim(scenario: Any, seed: int | None = None, agents: int | None = None, write: bool = False) -> SimResult:
        return run_sim(scenario, seed=seed, agents=agents, out=tmp_path / "sim-{name}" if write else None)

    return sim


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """Attach the log tails of the test's fleets to its report when it failed (any phase)."""
    outcome = yield
    rep = outcome.get_result()
    fleets = item.stash.get(_FLEETS, None)
    if not rep.failed or not fleets or getattr(rep, "_swarm_logs", False):
        return
    rep._swarm_logs = True  # once per report
    for k, fl in enumerate(fleets):
        for name, tail in fl.log_tails():
            rep.sections.append((f"swarm log fleet-{k} {fl.fleet_name} {name}", tail))
