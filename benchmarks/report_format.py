"""The formatting helpers of benchmarks/report.py: numbers, tables, the machine line, a section's record.

Every helper takes what a benchmark's JSON holds (possibly nothing) and gives Markdown text; a missing
figure is shown as '-', never invented.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

NOT_RUN = "not run"


def dig(data: Any, *path: str | int) -> Any:
    """``data[path[0]][path[1]]...``, or None where a step is missing."""
    for key in path:
        if isinstance(data, dict):
            data = data.get(key)
        elif isinstance(data, list) and isinstance(key, int) and -len(data) <= key < len(data):
            data = data[key]
        else:
            return None
    return data


def num(x: Any, digits: int = 3) -> str:
    """A number with `digits` significant digits (integers kept whole), '-' for None or NaN."""
    if x is None or isinstance(x, bool):
        return "-" if x is None else str(x).lower()
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        if not math.isfinite(x):
            return "-"
        if x == 0.0:
            return "0"
        if abs(x) >= 10 ** digits:
            return f"{x:,.0f}"
        if abs(x) < 1e-3:
            return f"{x:.1e}"
        return f"{x:.{digits}g}"
    return str(x)


def fixed(x: Any, decimals: int = 3) -> str:
    """A length or an error with a fixed number of decimals ('0.000'), '-' for None."""
    return "-" if not isinstance(x, (int, float)) or isinstance(x, bool) else f"{x:.{decimals}f}"


def pct(x: Any, digits: int = 2) -> str:
    """A ratio (0.0123) as a percentage ('1.23 %')."""
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def rows_of(data: Any) -> list[dict[str, Any]]:
    """A benchmark's rows: the JSON itself when it is a list, else its "rows" (or "cells")."""
    if isinstance(data, list):
        return data
    if isinstance(data, dict):
        return list(data.get("rows") or data.get("cells") or [])
    return []


def machine_line(data: Any, name: str) -> str:
    """What the JSON says about the machine and the software, or that it does not say."""
    meta = {}
    if isinstance(data, dict):
        for key in ("machine", "meta"):
            if isinstance(data.get(key), dict):
                meta.update(data[key])
        for key in ("cpu_count", "machine", "python", "numpy", "processor"):
            if not isinstance(data.get(key), (dict, list)) and data.get(key) not in (None, ""):
                meta.setdefault(key, data[key])
    shown = [
        f"{label} {meta[key]}"
        for key, label in (
            ("cpu_model", "CPU"),
            ("cpus", "CPUs"),
            ("cpu_count", "CPUs"),
            ("machine", "arch"),
            ("platform", "platform"),
            ("python", "Python"),
            ("numpy", "NumPy"),
            ("zenoh", "zenoh"),
            ("numba", "numba"),
            ("date", "run"),
        )
        if meta.get(key) not in (None, "") and not isinstance(meta.get(key), (dict, list))
    ]
    if not shown:
        return f"Machine: not recorded in `{name}`."
    return "Machine: " + ", ".join(shown) + "."


@dataclass(frozen=True)
class Section:
    """One benchmark's part of docs/results.md."""

    title: str
    json_name: str
    command: str
    what: str
    render: Callable[[Any], list[str]]

    @property
    def anchor(self) -> str:
        return re.sub(r"[^a-z0-9 -]", "", self.title.lower()).replace(" ", "-")


def load(results_dir: Path, name: str) -> Any:
    """The parsed JSON of one benchmark, or None when it was not run (or is not readable JSON)."""
    path = results_dir / name
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
