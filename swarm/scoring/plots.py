"""Paper-style figures of a run, as PNG (matplotlib, Agg backend: works headless in CI).

Left: trajectories (vehicle solid, PSO reference dotted) and targets in the plane, obstacles drawn,
as in the paper's Fig. 1, 4, 8, 11-12; with own goals, each agent's goal (x) and the straight line to it
(dashed) in the agent's colour. Right: for one agent, x and y against time with the target
and the reference (Fig. 2, 5, 7, 9); for a fleet, every pairwise distance against time with dd_ij
and c marked (Fig. 13).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from swarm.scenario.events import FenceRecord, FormationRecord, PushRecord, TargetRecord
from swarm.scoring.metrics import _OWN_GOAL_SHAPES, _pair_distances, own_goals
from swarm.scoring.runlog import RunLog
from swarm.wire.messages import CircleObstacleMsg

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def plot_run(rec: RunLog, path: str | Path, *, title: str, duration_s: float, dd_ij_m: float, c_m: float) -> Path:
    """Write the run's figure to `path` and return it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tg, pos, ref = rec.grid(0.05, duration_s)
    n = len(rec.agents)
    drained = any(c < 0.999 for s in rec.battery.values() for _, c in s)
    fig, axes = plt.subplots(1, 3 if drained else 2, figsize=(19 if drained else 13, 5.5), constrained_layout=True)
    ax, bx = axes[0], axes[1]
    if drained:
        _plot_battery(axes[2], rec, colours=plt.rcParams["axes.prop_cycle"].by_key()["color"])
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    targets = [e for e in rec.events if isinstance(e, TargetRecord) and e.agent is None]
    _plot_trajectories(ax, rec, pos, ref, colours)
    _plot_own_goals(ax, rec, pos, colours)
    _plot_targets(ax, targets, tg, pos, duration_s)
    _plot_formation_sites(ax, rec)
    _plot_obstacles(ax, rec)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{title}: trajectories (x = targets)")

    if n == 1:
        _plot_axes_of_one(bx, rec, tg, pos, ref, targets, duration_s, colours)
    elif n > 12:  # too many pairs to draw: the closest pair at each instant
        _plot_closest_pair(bx, tg, pos, n, dd_ij_m, c_m)
    else:
        _plot_pair_distances(bx, rec, tg, pos, targets, dd_ij_m, c_m)
    bx.set_xlabel("time [s]")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=7, loc="best")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plot_trajectories(ax: Axes, rec: RunLog, pos: np.ndarray, ref: np.ndarray, colours: list[str]) -> None:
    """Each agent's path (solid), its PSO reference (dotted) and its first position (a dot), in its colour."""
    n = len(rec.agents)
    for j, a in enumerate(rec.agents):
        col = colours[j % len(colours)]
        ax.plot(pos[:, j, 0], pos[:, j, 1], "-", color=col, lw=1.6, label=f"{a} real" if n <= 6 else None)
        ax.plot(ref[:, j, 0], ref[:, j, 1], ":", color=col, lw=1.0, label=f"{a} PSO reference" if n <= 6 else None)
        first = np.flatnonzero(~np.isnan(pos[:, j, 0]))
        if len(first):
            ax.plot(pos[first[0], j, 0], pos[first[0], j, 1], "o", color=col, ms=5)


def _plot_own_goals(ax: Axes, rec: RunLog, pos: np.ndarray, colours: list[str]) -> None:
    """With own goals (more than one distinct goal), each agent's goal (x) and the dashed line to it from its start."""
    goals = own_goals(rec)
    if len({(g[1], g[2]) for g in goals.values()}) > 1:  # own goals: each agent's, in its colour, and its line
        for j, a in enumerate(rec.agents):
            g = goals.get(a)
            first = np.flatnonzero(~np.isnan(pos[:, j, 0]))
            if g is None or not len(first):
                continue
            col = colours[j % len(colours)]
            ax.plot([pos[first[0], j, 0], g[1]], [pos[first[0], j, 1], g[2]], "--", color=col, lw=0.5, alpha=0.5)
            ax.plot(g[1], g[2], "x", color=col, ms=6, mew=1.5)


def _plot_targets(ax: Axes, targets: list[TargetRecord], tg: np.ndarray, pos: np.ndarray, duration_s: float) -> None:
    """The fleet's targets (x, labelled T1, T2, ...) and, for 2 to 12 agents, the formation at the end of each phase."""
    n = pos.shape[1]
    for i, e in enumerate(targets):
        ax.plot(e.x_m, e.y_m, "kx", ms=9, mew=2)
        ax.annotate(f"T{i + 1}", (e.x_m, e.y_m), textcoords="offset points", xytext=(6, 6))
        if 1 < n <= 12:  # the formation at the end of the phase (Fig. 11): its polygon, agents as dots
            t_end = targets[i + 1].t_s if i + 1 < len(targets) else duration_s
            k = min(len(tg) - 1, max(0, int(np.searchsorted(tg, t_end)) - 1))
            p = pos[k, :, :2]
            if not np.isnan(p).any():
                ang = np.arctan2(p[:, 1] - e.y_m, p[:, 0] - e.x_m)
                ring = p[np.argsort(ang)]
                ax.fill(ring[:, 0], ring[:, 1], color="0.5", alpha=0.12, lw=0)
                ax.plot(*np.vstack([ring, ring[:1]]).T, "-", color="0.35", lw=0.8)


def _plot_formation_sites(ax: Axes, rec: RunLog) -> None:
    """Each agent's site (+) of every formation event, except antipodes and random goals."""
    for e in rec.events:
        if isinstance(e, FormationRecord) and e.shape not in _OWN_GOAL_SHAPES:  # each agent's site
            sites = np.array(list(e.sites.values()))
            ax.plot(sites[:, 0], sites[:, 1], "k+", ms=6, mew=1, label="formation sites")


def _plot_battery(ax: Axes, rec: RunLog, colours: list[str]) -> None:
    """Each agent's battery charge over the run (the simulated vehicle's, or its autopilot's report)."""
    for k, (agent, samples) in enumerate(sorted(rec.battery.items())):
        t, c = zip(*samples, strict=True)
        ax.plot(t, [100.0 * v for v in c], color=colours[k % len(colours)], lw=1.0,
                label=agent if len(rec.battery) <= 12 else None)  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel("battery [%]")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=7, loc="best")
    ax.set_title("battery per agent")


def _plot_obstacles(ax: Axes, rec: RunLog) -> None:
    """Every obstacle ever added: a filled circle, or a wall as a thick line with round caps; every fence, dashed."""
    import matplotlib.pyplot as plt

    for e in rec.events:
        if isinstance(e, FenceRecord) and e.polygon_m is not None:
            xs, ys = zip(*[*e.polygon_m, e.polygon_m[0]], strict=True)
            ax.plot(xs, ys, "--", color="tab:red", lw=1.2, alpha=0.8, label="fence")

    for _t, _oid, obs in rec.obstacles:
        if obs is None:
            continue
        if isinstance(obs, CircleObstacleMsg):
            ax.add_patch(plt.Circle(obs.centre_m, obs.radius_m, color="0.4", alpha=0.6))
        else:
            (x1, y1), (x2, y2) = obs.a_m, obs.b_m
            ax.plot(
                [x1, x2],
                [y1, y2],
                "-",
                color="0.3",
                lw=max(2.0, 2 * obs.radius_m * 40),
                alpha=0.7,
                solid_capstyle="round",
            )


def _plot_axes_of_one(
    bx: Axes,
    rec: RunLog,
    tg: np.ndarray,
    pos: np.ndarray,
    ref: np.ndarray,
    targets: list[TargetRecord],
    duration_s: float,
    colours: list[str],
) -> None:
    """One agent: x and y against time, real, PSO reference and target (a step), pushes as red lines."""
    for k, name, col in ((0, "x", colours[0]), (1, "y", colours[1])):
        bx.plot(tg, pos[:, 0, k], "-", color=col, label=f"{name} real")
        bx.plot(tg, ref[:, 0, k], ":", color=col, label=f"{name} PSO")
        tt = [0.0] + [e.t_s for e in targets] + [duration_s]
        vals = [np.nan] + [e.x_m if k == 0 else e.y_m for e in targets]
        bx.step(tt[:-1] + [tt[-1]], vals + [vals[-1]], where="post", color=col, alpha=0.4, lw=3, label=f"{name} target")
    for e in rec.events:
        if isinstance(e, PushRecord):
            bx.axvline(e.t_s, color="r", ls="--", lw=0.8)
    bx.set_ylabel("position [m]")
    bx.set_title("position per axis (red: pushes)")


def _plot_closest_pair(bx: Axes, tg: np.ndarray, pos: np.ndarray, n: int, dd_ij_m: float, c_m: float) -> None:
    """More than 12 agents: the distance of the closest pair against time, with dd_ij and c marked."""
    d_k = (_pair_distances(pos[k : k + 1]) for k in range(len(tg)))
    closest = np.array([np.nan if np.isnan(d).all() else np.nanmin(d) for d in d_k])
    bx.plot(tg, closest, lw=1.2, label="closest pair")
    bx.axhline(dd_ij_m, color="g", ls="--", label=f"dd_ij = {dd_ij_m:g} m")
    bx.axhline(c_m, color="r", ls="--", label=f"c = {c_m:g} m")
    bx.set_ylim(0, max(3.0, dd_ij_m * 1.5))
    bx.set_ylabel("min pairwise distance [m]")
    bx.set_title(f"closest pair among {n} agents")


def _plot_pair_distances(
    bx: Axes,
    rec: RunLog,
    tg: np.ndarray,
    pos: np.ndarray,
    targets: list[TargetRecord],
    dd_ij_m: float,
    c_m: float,
) -> None:
    """2 to 12 agents: every pairwise distance against time, dd_ij and c marked, each target's time dotted."""
    n = len(rec.agents)
    d = _pair_distances(pos)
    iu, ju = np.triu_indices(n, 1)
    for p in range(d.shape[1]):
        bx.plot(tg, d[:, p], lw=1.0, label=f"{rec.agents[iu[p]]}-{rec.agents[ju[p]]}" if n <= 4 else None)
    bx.axhline(dd_ij_m, color="g", ls="--", label=f"dd_ij = {dd_ij_m:g} m")
    bx.axhline(c_m, color="r", ls="--", label=f"c = {c_m:g} m")
    bx.set_ylim(0, max(6.0, dd_ij_m * 2))
    bx.set_ylabel("pairwise distance [m]")
    bx.set_title("distances between agents")
    for e in targets:
        bx.axvline(e["t_s"], color="k", ls=":", lw=0.8)
