"""Order of the suite, and the launches that start with it (tests/early_start.py).

The unit tests run first, then the integration tests (each group in collection order). A test
marked `@pytest.mark.early_start(RUN)` checks a long `swarm launch` RUN that the session starts
when its first test starts, so that the run's wall-clock flight overlaps the unit tests instead
of adding to the suite; those tests come right after the unit tests, each waits for its run and
then asserts on it, and the other integration tests (which start fleets of their own) follow
once every early run has ended.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.early_start import EarlyLanes, EarlyLaunch


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "early_start(run): the test checks an EarlyLaunch that the session starts with its first test"
    )


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Unit tests, then the early_start tests (their runs are done or nearly), then the other integration tests."""

    def group(item: pytest.Item) -> int:
        if "integration" not in item.path.parts:
            return 0
        return 1 if item.get_closest_marker("early_start") else 2

    items.sort(key=group)  # stable: collection order within each group


@pytest.fixture(scope="session", autouse=True)
def _early_starts(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Start the early runs of the selected tests, in their order; stop what still runs at the end."""
    runs: list[EarlyLaunch] = []
    for item in request.session.items:
        for mark in item.iter_markers("early_start"):
            run = mark.args[0]
            if not isinstance(run, EarlyLaunch):
                raise TypeError(f"{item.nodeid}: early_start takes an EarlyLaunch, not {run!r}")
            if run not in runs:
                runs.append(run)
    # Made here, on the main thread: pytest's temp factory is not thread-safe (two threads creating its
    # base directory at once end with one of them refused as "not a normalized and relative path").
    dirs = {run.name: tmp_path_factory.mktemp(f"early-{run.name}") for run in runs}
    lanes = EarlyLanes(runs, dirs.__getitem__)
    lanes.start()
    try:
        yield
    finally:
        lanes.stop()
