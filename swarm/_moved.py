"""Old module paths, still importing: each is the module it moved to (docs/contract.md, "Python API").

The modules of `swarm/` and `agents/` moved into subpackages that name their layer
(docs/design.md). Code written against an old path keeps working: `import swarm.keys` gives the
module `swarm.wire.keys` itself (the same object, so a monkeypatch on one is seen through the
other), with a DeprecationWarning naming the new path. Nothing of the project imports an old path
(tests/unit/test_layers.py checks it), and no file stands at one.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
import warnings
from collections.abc import Sequence

MOVED: dict[str, str] = {
    "agents.entry": "agents.live.entry",
    "agents.footprint": "agents.live.footprint",
    "agents.host": "agents.live.host",
    "agents.link": "agents.live.link",
    "agents.loop": "agents.live.loop",
    "agents.membership": "agents.live.membership",
    "agents.processes": "swarm.run.process_groups",
    "agents.receive": "agents.live.receive",
    "agents.runtime": "agents.live.runtime",
    "agents.stats": "agents.live.stats",
    "agents.whatif": "swarm.run.whatif",
    "swarm.cli_fleet": "swarm.cli.fleet_cmds",
    "swarm.cli_record": "swarm.cli.record_cmds",
    "swarm.cli_run": "swarm.cli.run_cmds",
    "swarm.events": "swarm.scenario.events",
    "swarm.fleet": "swarm.client.fleet",
    "swarm.keys": "swarm.wire.keys",
    "swarm.launch": "swarm.run.launch",
    "swarm.launch_processes": "swarm.run.launched",
    "swarm.memory_bus": "swarm.bus.memory_bus",
    "swarm.messages": "swarm.wire.messages",
    "swarm.metrics": "swarm.scoring.metrics",
    "swarm.neighbourhood": "swarm.world.neighbourhood",
    "swarm.obstacles": "swarm.world.obstacles",
    "swarm.options": "swarm.bus.options",
    "swarm.params": "swarm.pso.params",
    "swarm.placement": "swarm.scenario.placement",
    "swarm.plots": "swarm.scoring.plots",
    "swarm.processes": "swarm.run.process_groups",
    "swarm.testing.processes": "swarm.testing.process_set",
    "swarm.transport": "swarm.bus.zenoh_config",
    "swarm.zenoh_bus": "swarm.bus.zenoh_bus",
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old paths of `MOVED`; loading one puts the new module under the old name."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: types.ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        """A spec for an old path (None for every other name: the normal finders take it)."""
        return importlib.util.spec_from_loader(fullname, self) if fullname in MOVED else None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        """A placeholder: `exec_module` swaps the real module in."""
        return types.ModuleType(spec.name)

    def exec_module(self, module: types.ModuleType) -> None:
        """Import the new module and register it under the old name (the import system returns that entry)."""
        new = MOVED[module.__name__]
        warnings.warn(f"{module.__name__} moved to {new}; import it from there", DeprecationWarning, stacklevel=2)
        sys.modules[module.__name__] = importlib.import_module(new)


def install() -> None:
    """Make the old paths importable (once per process; `import swarm` and `import agents` call it)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
