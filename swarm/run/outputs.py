"""What a run leaves in its output folder (metrics.json, the figure, extra JSON) and whether it passed.

Shared by the command line (`swarm sim`, `launch`, `demo`) and the test kit (`swarm_sim`), so that a
run in a test writes what the same run from the command line writes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_outputs(out: Path, metrics: dict, rec: Any, scn: Any, extra: dict[str, Any] | None = None) -> None:
    """metrics.json, the PNG figure and any extra JSON files in `out`."""
    from swarm.scoring.plots import plot_run

    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    for name, data in (extra or {}).items():
        (out / name).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    plot_run(
        rec,
        out / f"{scn.name}.png",
        title=scn.name,
        duration_s=scn.duration_s,
        dd_ij_m=scn.params.dd_ij_m,
        c_m=scn.params.c_m,
    )


def passes(metrics: dict) -> bool:
    """A run 'did what was asked' when no pair came closer than c."""
    return metrics["safety_violations"] == 0
