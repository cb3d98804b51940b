"""One agent process of a test fleet: where it starts, its config file, its kernels, its record.

The harness (`swarm.testing.harness`) starts agents as `python -m agents` processes; this module
holds what it needs for each of them that is not about the fleet: default start positions, the
agent TOML file made from a dict, the one-off numba warm-up, the record of a started process, and
reading its log.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path
from typing import Any

from swarm.run.process_groups import spawn_group, wait_or_kill

SPREAD_PITCH_M = 2.0  # default start grid: farther apart than c + guard, within range_m of a neighbour
LOG_TAIL_LINES = 40
WARM_UP_TIMEOUT_S = 120.0

# Compiles (cold numba cache) the vehicle and planner kernels, in a process of its own: the library
# does not import `agents`. Once per test process, before its first agent, so that with a cold cache
# (a fresh CI runner) the kernels are compiled once instead of by every agent at the same time, each
# slowing the others down. Skipped when the cache already holds an index for every cached kernel
# module that is newer than its source (a warm-up would then only cost an interpreter start).
_WARM_UP = (
    "from agents.config import AgentConfig; from agents.warmup import warm_up; warm_up(AgentConfig(id='warm-up'))"
)
_warmed = False
_CACHED_KERNEL = re.compile(r"^\s*@(numba\.)?n?jit\(.*\bcache=True", re.M)  # a decorator, not a mention


def numba_cache_looks_warm() -> bool:
    """Whether the agents' numba kernels look compiled and cached already (False when in doubt).

    True if every module of `swarm` and `sim` with cached kernels has a cache index newer than its
    source, next to it (`__pycache__`) or under NUMBA_CACHE_DIR.
    """
    roots = [Path(spec.origin).parent for name in ("swarm", "sim") if (spec := find_spec(name)) and spec.origin]
    sources = [p for r in roots for p in r.rglob("*.py") if _CACHED_KERNEL.search(p.read_text(errors="replace"))]
    extra = [Path(d) for d in [os.environ.get("NUMBA_CACHE_DIR")] if d]
    for src in sources:
        indexes = [i for d in [src.parent / "__pycache__", *extra] for i in d.rglob(f"{src.stem}.*.nbi")]
        if not any(i.stat().st_mtime >= src.stat().st_mtime for i in indexes):
            return False
    return bool(sources)


def warm_numba_cache(log_path: Path) -> bool:
    """Fill the numba cache for the agents (once per process, unless it looks warm already).

    Returns:
        True if the cache looked warm or the warm-up process succeeded.
    """
    global _warmed
    if _warmed:
        return True
    if numba_cache_looks_warm():
        _warmed = True
        return True
    proc = spawn_group([sys.executable, "-c", _WARM_UP], log_path)
    try:
        proc.wait(timeout=WARM_UP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pass
    finally:
        wait_or_kill(proc, 0.0)  # gone already, or killed now
    _warmed = True  # whatever happened: the agents compile for themselves, and say why in their logs
    return proc.returncode == 0


def safe_spread(n: int, pitch_m: float = SPREAD_PITCH_M) -> list[tuple[float, float]]:
    """`n` start positions on a square grid of pitch `pitch_m`, centred on the origin (row-major)."""
    side = max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / side) if n else 0
    x0, y0 = -(side - 1) * pitch_m / 2, -(rows - 1) * pitch_m / 2
    return [(round(x0 + (i % side) * pitch_m, 6), round(y0 + (i // side) * pitch_m, 6)) for i in range(n)]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"agent config values must be str, bool, int or float, got {type(v).__name__}")


def config_toml(config: Mapping[str, Any]) -> str:
    """An agent TOML file (AgentConfig fields) from a dict; nested dicts (`params`) become tables."""
    flat = [f"{k} = {_toml_value(v)}" for k, v in config.items() if not isinstance(v, Mapping)]
    tables = [
        "\n".join([f"[{k}]", *(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())])
        for k, v in config.items()
        if isinstance(v, Mapping)
    ]
    return "\n\n".join(["\n".join(flat), *tables]).strip() + "\n"


@dataclass
class AgentProcess:
    """One agent process of the fleet (a restarted agent gets a new one)."""

    id: str
    endpoint: str | None  # where it listens; None for a client of the router
    proc: subprocess.Popen[bytes]
    log_path: Path
    x0_m: float
    y0_m: float
    args: tuple[str, ...] = ()
    env: dict[str, str] = field(default_factory=dict)

    @property
    def pid(self) -> int:
        """Its pid, which is also its process group id."""
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        """Its exit code, or None while it runs."""
        return self.proc.poll()

    def log(self) -> str:
        """Everything it wrote so far (stdout and stderr)."""
        return read_log(self.log_path)


def read_log(path: Path) -> str:
    """The text of a log file; empty if it is not there (yet)."""
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    """The last `lines` lines of a log file, or "(empty log)"."""
    return "\n".join(read_log(path).splitlines()[-lines:]) or "(empty log)"
