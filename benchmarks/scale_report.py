"""The scale benchmark's table (printed) and figures (one PNG per metric against N, a line per series).

A series is one topology, state filter and number of agents per process; the rows are
scale.json's `rows`, so both can be drawn again from a saved file:

    python benchmarks/scale_report.py benchmarks/results/scale.json [--out FILE.json] [--quick]

prints the table, draws the figures beside `--out` (as <FILE>-*.png) and writes to `--out` what it
drew: the input, its rows' count and the figures (default /tmp/scale_report.json, so that the
committed figures stay as they are). `--quick` changes nothing but the JSON's `"quick"` (the report of
a file takes a second or two anyway); `benchmarks/run_quick.py` gives it the JSON of `scale.py --quick`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

COLS = [
    ("n", "N"),
    ("topology", "topology"),
    ("filter", "filter"),
    ("agents_per_process", "K"),
    ("membership_s", "member s"),
    ("miss_ratio", "miss %"),
    ("rx_msgs_s", "rx msg/s"),
    ("rx_msgs_s_steady", "rx steady"),
    ("cell_peers_lattice", "in cells"),
    ("range_peers_lattice", "in range"),
    ("rx_B_s", "rx B/s"),
    ("latency_ms_p50", "lat p50 ms"),
    ("latency_ms_p99", "lat p99 ms"),
    ("cpu_pct_agent", "CPU %/agent"),
    ("rss_MiB", "RSS MiB"),
    ("pss_MiB", "PSS MiB"),
    ("min_sep_m", "min sep m"),
    ("violations", "viol"),
    ("agent_view_closest_m", "closest (agents) m"),
]


def fmt(key: str, v: Any) -> str:
    """One cell: "-" for a missing figure, the miss ratio in %, floats to 2 digits (whole from 100)."""
    if v is None:
        return "-"
    if key == "miss_ratio":
        return f"{100 * v:.2f}"
    if isinstance(v, float):
        return f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def print_table(rows: list[dict[str, Any]]) -> None:
    """The rows under the COLS headings, right-aligned, then one line per run that failed."""
    cells = [[h for _k, h in COLS]] + [[fmt(k, r.get(k)) for k, _h in COLS] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(COLS))]
    for j, c in enumerate(cells):
        print("  ".join(x.rjust(w) for x, w in zip(c, widths, strict=True)))
        if j == 0:
            print("  ".join("-" * w for w in widths))
    for r in rows:
        if "error" in r:
            print(f"N={r['n']} {r['topology']} {r['filter']} K={r['agents_per_process']}: {r['error']}")


def plot(rows: list[dict[str, Any]], out_dir: Path, stem: str = "scale") -> list[Path]:
    """One PNG per metric, `<out_dir>/<stem>-<metric>.png`, N on a log axis; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = [
        ("membership_s", "time to full membership [s]"),
        ("miss_ratio", "deadline-miss ratio"),
        ("rx_msgs_s", "inbound states per agent [1/s]"),
        ("latency_ms_p99", "state latency p99 [ms]"),
        ("cpu_pct_agent", "CPU per agent [% of a core]"),
        ("rss_MiB", "RSS per process [MiB]"),
    ]
    paths = []
    series: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        series.setdefault(f"{r['topology']}, {r['filter']}, K={r['agents_per_process']}", []).append(r)
    for key, label in figs:
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        for name, rs in series.items():
            pts = sorted((r["n"], r[key]) for r in rs if r.get(key) is not None)
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", label=name)
        ax.set_xscale("log")
        ax.set_ylim(bottom=0)  # every figure is a rate, a time or a size: its zero is the reference
        ax.set_xlabel("agents N")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=7)
        p = out_dir / f"{stem}-{key}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    """Print the table of a scale JSON and draw its figures (see the module docstring)."""
    from harness import add_quick_option, run_meta, write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input", type=Path, help="a JSON file written by scale.py")
    add_quick_option(ap, "the same report (it takes seconds anyway)")
    default = Path(tempfile.gettempdir()) / "scale_report.json"
    ap.add_argument("--out", type=Path, default=default, help=f"the JSON file (default {default})")
    a = ap.parse_args(argv)
    rows = json.loads(a.input.read_text())["rows"]
    print_table(rows)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    pngs = plot(rows, a.out.parent, a.out.stem)
    res = {"meta": run_meta(), "quick": a.quick, "input": str(a.input), "rows": len(rows),
           "errors": sum("error" in r for r in rows), "figures": [str(p) for p in pngs]}
    print(f"wrote {write_json(a.out, res)} and {len(pngs)} figures ({a.out.parent}/{a.out.stem}-*.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
