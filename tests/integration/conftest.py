"""The integration tests fly real fleets through the package's own pytest plugin (swarm.testing.plugin).

The `swarm_fleet` fixture starts real `python -m agents` processes on free loopback ports, each in
its own process group, in a fleet named `t-<random>`, and stops them all by pid at the end of each
test; a failing test's report carries its agents' log tails. The plugin is loaded from the
package's `pytest11` entry point; an environment installed before that entry point existed (or
run with PYTEST_DISABLE_PLUGIN_AUTOLOAD) gets it registered here.
"""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    pm = config.pluginmanager
    if not pm.has_plugin("swarm") and not pm.has_plugin("swarm.testing.plugin"):
        pm.import_plugin("swarm.testing.plugin")
