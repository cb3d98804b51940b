"""Fixtures shared by the unit tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.unit.test_seam import Bus


@pytest.fixture
def bus() -> Iterator[Bus]:
    """An in-memory fleet (agents and Fleet clients on one fake bus); its agents are closed after the test."""
    b = Bus()
    yield b
    for a in b.agents:
        a.close()
