"""The operator's command line against a test's fleet: `python -m swarm.cli VERB ... --fleet F --connect E`."""

from __future__ import annotations

import subprocess
import sys

from swarm.testing import SwarmFleet


def cli(fleet: SwarmFleet, *args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    """Run one `swarm` command against `fleet`'s first agent, as an operator would; its exit code and output."""
    base = ["--fleet", fleet.fleet_name, "--connect", fleet.endpoints[0]]
    cmd = [sys.executable, "-m", "swarm.cli", *args, *base]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
