"""The agent process's footprint: which pages it may drop after warm-up."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from agents.live.footprint import _clean_mappings

SMAPS = """\
7f0000000000-7f0000100000 r--p 00000000 08:01 11 /venv/llvmlite/binding/libllvmlite.so
Rss:                 400 kB
Private_Dirty:         0 kB
Anonymous:             0 kB
7f0000100000-7f0000400000 r-xp 00100000 08:01 11 /venv/llvmlite/binding/libllvmlite.so
Rss:                3000 kB
Private_Dirty:         0 kB
Anonymous:             0 kB
7f0000400000-7f0000410000 r--p 00400000 08:01 11 /venv/llvmlite/binding/libllvmlite.so
Private_Dirty:        64 kB
Anonymous:            64 kB
7f0000410000-7f0000420000 rw-p 00410000 08:01 11 /venv/llvmlite/binding/libllvmlite.so
Private_Dirty:         0 kB
7f0000500000-7f0000600000 r-xp 00000000 08:01 12 /usr/lib/libc.so.6
Private_Dirty:         0 kB
7f0000600000-7f0000700000 rw-p 00000000 00:00 0
Anonymous:           100 kB
"""


def test_only_clean_read_only_mappings_of_the_compiler_are_chosen() -> None:
    # relro with relocated (dirty) pages, writable data, other libraries and anonymous memory stay
    assert _clean_mappings(SMAPS, ("libllvmlite",)) == [
        (0x7F0000000000, 0x7F0000100000),
        (0x7F0000100000, 0x7F0000400000),
    ]


_DROP_THEN_RUN = """
import numpy as np
from numba import njit
from agents.live.footprint import release_compiler_pages
from sim.quadrotor import Quadrotor
q = Quadrotor(dt_s=0.002)
q.step(np.array([0.0, 0.0, 1.0]), 0.02)  # numba initialised, kernels loaded
before = q.state.copy()
released = release_compiler_pages()
q.step(np.array([0.0, 0.0, 1.0]), 0.02)
moved = not np.array_equal(q.state, before)
@njit(cache=False)
def twice(x):
    return 2.0 * x
print(released, moved, twice(1.5))
"""


@pytest.mark.timeout(120)
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/smaps is Linux only")
def test_kernels_still_run_and_compile_after_the_pages_are_dropped() -> None:
    # in a fresh process, as an agent calls it. Right after `pip install` the compiler library's pages
    # are still dirty in the page cache (Shared_Dirty, written back within about 30 s) and none may
    # be dropped yet: write them back first, as any later start finds them
    os.sync()
    out = subprocess.run([sys.executable, "-c", _DROP_THEN_RUN], capture_output=True, text=True, timeout=110)
    assert out.returncode == 0, out.stderr
    released, moved, twice = out.stdout.split()
    assert int(released) > 0 and moved == "True"
    assert float(twice) == 3.0  # the compiler faults its pages back in


_WARM_THEN_FLY = """
import importlib, pkgutil
from numba.core.registry import CPUDispatcher
kernels = {}
for pkg in ("swarm", "agents", "sim"):
    for m in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + "."):
        # not in an agent process: the test kit, recordings, scoring, and lockstep's rounds of states
        skip = ("swarm.testing", "swarm.recording", "swarm.scoring", "agents.inbox", "agents.lockstep")
        if m.name.startswith(skip) or m.name.endswith("__main__"):
            continue
        for name, v in vars(importlib.import_module(m.name)).items():
            if isinstance(v, CPUDispatcher):
                kernels[v.py_func.__module__ + "." + name] = v
from agents.config import AgentConfig
from agents.warmup import warm_up
from agents.lockstep import run_lockstep
from swarm.scenario import load_scenario, shipped_scenario
warm_up(AgentConfig(id="a", fleet="f"))
warm = {k: len(v.signatures) for k, v in kernels.items()}
for name in ("paper-4.2a", "paper-4.4", "swap-circle"):  # obstacles, a formation, a crowd kept apart
    run_lockstep(load_scenario(shipped_scenario(name)).with_agents(8) if name == "swap-circle"
                 else load_scenario(shipped_scenario(name)), 0)
print(len(kernels), sorted(k for k, v in kernels.items() if len(v.signatures) != warm[k]))
"""


def test_warm_up_compiles_every_kernel_an_agent_flies_with() -> None:
    """A kernel first met in the control loop loads (or compiles) there: with the compiler's pages
    dropped and 20 agents starting on 2 cores, every agent's loop stalled for about 22 s."""
    out = subprocess.run([sys.executable, "-c", _WARM_THEN_FLY], capture_output=True, text=True, timeout=110)
    assert out.returncode == 0, out.stderr[-2000:]
    n, late = out.stdout.strip().split(" ", 1)
    assert int(n) >= 20 and late == "[]", out.stdout
