"""The paper's figures: Fig. 2 (a snapshot of the swarm) and Fig. 3 (the four metric curves, one colour per run).

Figures are drawn with matplotlib's object API on a ``Figure`` rendered by the Agg canvas, so nothing
here touches pyplot's global state or needs a display, and a process that also runs an interactive
dashboard keeps its own backend. Each function writes one PNG and returns its path.

Kept out: computing anything (the inputs are positions, edges and metrics rows already computed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import is_color_like
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from numpy.typing import NDArray

from sim_server.rundir import MetricsRow

FALLBACK_COLOURS = ("tab:purple", "tab:orange", "tab:cyan", "tab:olive", "tab:brown", "tab:pink")
DPI = 120
"""Resolution of every figure (dots per inch)."""


def _colour(name: str, k: int) -> str:
    return name if is_color_like(name) else FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)]


def _save(fig: Figure, path: Path | str) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(out, dpi=DPI)
    return out


def fig2_snapshot(positions: NDArray[np.float64], groups: NDArray[np.int64], group_names: Sequence[str],
                  obstacles: NDArray[np.float64], obstacle_radius: float, edges: Sequence[tuple[int, int]],
                  targets: NDArray[np.float64] | None, path: Path | str, title: str = "",
                  trails: NDArray[np.float64] | None = None) -> Path:
    """Fig. 2: robots (N, 2) coloured by subgroup (N,) (group names used as colours when they are
    matplotlib colours), obstacles (K, 2) as grey discs, enforced edges as thin lines, targets (N, 2) as
    small crosses, and with ``trails`` (T, N, 2: the positions of the steps so far) each robot's trajectory;
    equal aspect, with a legend. See ``fig2_figure``."""
    return _save(fig2_figure(positions, groups, group_names, obstacles, obstacle_radius, edges, targets, title,
                             trails), path)


def fig2_figure(positions: NDArray[np.float64], groups: NDArray[np.int64], group_names: Sequence[str],
                obstacles: NDArray[np.float64], obstacle_radius: float, edges: Sequence[tuple[int, int]],
                targets: NDArray[np.float64] | None, title: str = "",
                trails: NDArray[np.float64] | None = None) -> Figure:
    """The ``Figure`` of ``fig2_snapshot`` (at ``DPI``), for callers that inspect it. Its one axes holds the
    robots of subgroup m as the collection with ``gid == f"robots-{m}"``."""
    x = np.asarray(positions, dtype=np.float64)
    g = np.asarray(groups, dtype=np.int64)
    fig = Figure(figsize=(6.4, 6.0), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    for k, (cx, cy) in enumerate(np.asarray(obstacles, dtype=np.float64).reshape(-1, 2)):
        ax.add_patch(Circle((cx, cy), obstacle_radius, facecolor="0.6", edgecolor="0.4", alpha=0.7,
                            label="obstacle" if k == 0 else None))
    names = list(group_names) + [f"group {m}" for m in range(len(group_names), int(g.max(initial=-1)) + 1)]
    if trails is not None:
        path = np.asarray(trails, dtype=np.float64).reshape(-1, x.shape[0], 2)
        for i in range(x.shape[0]):
            ax.plot(path[:, i, 0], path[:, i, 1], color=_colour(names[g[i]], int(g[i])), linewidth=0.7,
                    alpha=0.45, zorder=1)
        ax.plot([], [], color="0.45", linewidth=0.9, label="trajectory so far")
    for n, (i, j) in enumerate(edges):
        ax.plot([x[i, 0], x[j, 0]], [x[i, 1], x[j, 1]], color="0.25", linewidth=0.6, zorder=2,
                label="enforced edge" if n == 0 else None)
    for m, name in enumerate(names):
        sel = g == m
        if not sel.any() and m >= len(group_names):
            continue
        colour = _colour(name, m)
        ax.scatter(x[sel, 0], x[sel, 1], s=18, color=colour, edgecolors="black", linewidths=0.3, zorder=4,
                   label=f"{name} ({int(sel.sum())})", gid=f"robots-{m}")
        if targets is not None:
            t = np.asarray(targets, dtype=np.float64)[sel]
            ax.scatter(t[:, 0], t[:, 1], s=14, marker="x", color=colour, linewidths=0.8, zorder=3)
    if targets is not None:
        ax.scatter([], [], s=14, marker="x", color="0.3", linewidths=0.8, label="task target")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize="small", framealpha=0.8)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    return fig


def fig3_metrics(runs: Mapping[str, Sequence[MetricsRow]], path: Path | str, title: str = "") -> Path:
    """Fig. 3: (a) safety margin with a zero line, (b) lambda2 (solid) and min subgroup lambda2 (dashed),
    (c) control perturbation, (d) mean task distance; one colour per run label."""
    fig = Figure(figsize=(11.0, 7.5), layout="constrained")
    axes = fig.subplots(2, 2)
    (a, b), (c, d) = axes
    for k, (label, rows) in enumerate(runs.items()):
        colour = f"C{k % 10}"
        step = [r.step for r in rows]
        a.plot(step, [r.safety_margin for r in rows], color=colour, label=label)
        b.plot(step, [r.lambda2 for r in rows], color=colour, label=f"{label} global")
        b.plot(step, [r.lambda2_min_subgroup for r in rows], color=colour, linestyle="--",
               label=f"{label} min subgroup")
        c.plot(step, [r.perturbation for r in rows], color=colour, label=label)
        d.plot(step, [r.task_distance for r in rows], color=colour, label=label)
    a.axhline(0.0, color="black", linewidth=0.8)
    panels = ((a, "(a) safety margin [m]"), (b, "(b) algebraic connectivity λ₂"),
              (c, "(c) control perturbation [(m/s)²]"), (d, "(d) mean distance to task [m]"))
    for ax, name in panels:
        ax.set_title(name, fontsize="medium")
        ax.set_xlabel("step")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if runs:
            ax.legend(fontsize="x-small")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
