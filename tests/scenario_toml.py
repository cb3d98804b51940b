"""Variants of the shipped scenarios for tests: a scenario's TOML, some fields changed, written to a file."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def to_toml(data: dict[str, Any]) -> str:
    """A small TOML writer for scenario dicts: scalars, lists, inline tables, tables and arrays of tables."""

    def val(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):  # an inline table (inside a table's list)
            return "{" + ", ".join(f"{kk} = {val(vv)}" for kk, vv in v.items()) + "}"
        return repr(v)

    lines: list[str] = []
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in data.items() if isinstance(v, list) and v and isinstance(v[0], dict)}
    lines += [f"{k} = {val(v)}" for k, v in data.items() if k not in tables and k not in arrays]
    for k, t in tables.items():
        lines += ["", f"[{k}]", *(f"{kk} = {val(vv)}" for kk, vv in t.items())]
    for k, rows in arrays.items():
        for row in rows:
            lines += ["", f"[[{k}]]", *(f"{kk} = {val(vv)}" for kk, vv in row.items())]
    return "\n".join(lines) + "\n"


def scenario_variant(name: str, path: Path, change: Callable[[dict[str, Any]], None]) -> Path:
    """scenarios/`name`.toml as a dict, changed in place by `change`, written to `path`; returns `path`."""
    scn = tomllib.loads((REPO / "scenarios" / f"{name}.toml").read_text())
    change(scn)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_toml(scn))
    return path
