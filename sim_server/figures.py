"""The paper's figures: Fig. 2 (a snapshot of the swarm) and Fig. 3 (the four metric curves, one colour per run).

Figures are drawn with matplotlib's object API on a ``Figure`` rendered by the Agg canvas, so nothing
here touches pyplot's global state or needs a display, and a process that also runs an interactive
dashboard keeps its own backend. Each function writes one PNG and returns its path. ``fig2_grid`` puts
several snapshots (e.g. one per method) in one figure; ``fig3_bands`` is Fig. 3 over several seeds per curve.

Kept out: computing anything (the inputs are positions, edges and metrics rows already computed) beyond the
mean and band over seeds that ``fig3_bands`` draws (``seed_bands``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import is_color_like
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from numpy.typing import NDArray

from sim_server.rundir import MetricsRow

FALLBACK_COLOURS = ("tab:purple", "tab:orange", "tab:cyan", "tab:olive", "tab:brown", "tab:pink")
DPI = 120
"""Resolution of every figure (dots per inch) but the grids."""
GRID_DPI = 80
"""Resolution of ``fig2_grid`` and ``fig3_bands`` (many panels and curves: kept small enough to commit)."""


def _colour(name: str, k: int) -> str:
    return name if is_color_like(name) else FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)]


def _save(fig: Figure, path: Path | str, dpi: int = DPI) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(out, dpi=dpi)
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


@dataclass(frozen=True)
class Fig2Panel:
    """What one Fig. 2 snapshot draws (the arguments of ``fig2_figure``), for ``fig2_grid``."""

    positions: NDArray[np.float64]
    groups: NDArray[np.int64]
    group_names: Sequence[str]
    obstacles: NDArray[np.float64]
    obstacle_radius: float
    edges: Sequence[tuple[int, int]]
    targets: NDArray[np.float64] | None
    title: str = ""
    trails: NDArray[np.float64] | None = None


def fig2_figure(positions: NDArray[np.float64], groups: NDArray[np.int64], group_names: Sequence[str],
                obstacles: NDArray[np.float64], obstacle_radius: float, edges: Sequence[tuple[int, int]],
                targets: NDArray[np.float64] | None, title: str = "",
                trails: NDArray[np.float64] | None = None) -> Figure:
    """The ``Figure`` of ``fig2_snapshot`` (at ``DPI``), for callers that inspect it. Its one axes holds the
    robots of subgroup m as the collection with ``gid == f"robots-{m}"``."""
    fig = Figure(figsize=(6.4, 6.0), dpi=DPI, layout="constrained")
    draw_fig2(fig.add_subplot(), Fig2Panel(positions, groups, group_names, obstacles, obstacle_radius, edges,
                                           targets, title, trails))
    return fig


def draw_fig2(ax: Axes, panel: Fig2Panel, legend: bool = True) -> None:
    """Draw one Fig. 2 snapshot into ``ax`` (see ``fig2_snapshot``)."""
    x = np.asarray(panel.positions, dtype=np.float64)
    g = np.asarray(panel.groups, dtype=np.int64)
    for k, (cx, cy) in enumerate(np.asarray(panel.obstacles, dtype=np.float64).reshape(-1, 2)):
        ax.add_patch(Circle((cx, cy), panel.obstacle_radius, facecolor="0.6", edgecolor="0.4", alpha=0.7,
                            label="obstacle" if k == 0 else None))
    group_names = list(panel.group_names)
    names = group_names + [f"group {m}" for m in range(len(group_names), int(g.max(initial=-1)) + 1)]
    if panel.trails is not None:
        path = np.asarray(panel.trails, dtype=np.float64).reshape(-1, x.shape[0], 2)
        for i in range(x.shape[0]):
            ax.plot(path[:, i, 0], path[:, i, 1], color=_colour(names[g[i]], int(g[i])), linewidth=0.7,
                    alpha=0.45, zorder=1)
        ax.plot([], [], color="0.45", linewidth=0.9, label="trajectory so far")
    for n, (i, j) in enumerate(panel.edges):
        ax.plot([x[i, 0], x[j, 0]], [x[i, 1], x[j, 1]], color="0.25", linewidth=0.6, zorder=2,
                label="enforced edge" if n == 0 else None)
    for m, name in enumerate(names):
        sel = g == m
        if not sel.any() and m >= len(group_names):
            continue
        colour = _colour(name, m)
        ax.scatter(x[sel, 0], x[sel, 1], s=18, color=colour, edgecolors="black", linewidths=0.3, zorder=4,
                   label=f"{name} ({int(sel.sum())})", gid=f"robots-{m}")
        if panel.targets is not None:
            t = np.asarray(panel.targets, dtype=np.float64)[sel]
            ax.scatter(t[:, 0], t[:, 1], s=14, marker="x", color=colour, linewidths=0.8, zorder=3)
    if panel.targets is not None:
        ax.scatter([], [], s=14, marker="x", color="0.3", linewidths=0.8, label="task target")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if panel.title:
        ax.set_title(panel.title)
    if legend:
        ax.legend(loc="upper right", fontsize="small", framealpha=0.8)
    ax.grid(True, linewidth=0.3, alpha=0.5)


def fig2_grid(panels: Sequence[Fig2Panel], path: Path | str, title: str = "", ncols: int = 4,
              dpi: int = GRID_DPI) -> Path:
    """Several Fig. 2 snapshots side by side (``ncols`` per row, shared axes limits), the legend once below;
    one PNG at ``dpi``."""
    if not panels:
        raise ValueError("fig2_grid: no panel to draw")
    ncols = max(1, min(ncols, len(panels)))
    nrows = -(-len(panels) // ncols)
    fig = Figure(figsize=(3.4 * ncols, 3.4 * nrows + 0.9), dpi=dpi, layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, sharey=True)).ravel()
    for ax, panel in zip(axes, panels, strict=False):
        draw_fig2(ax, panel, legend=False)
        ax.title.set_fontsize("medium")
        ax.label_outer()  # axis labels on the outer panels only (the limits are shared)
    for k, ax in enumerate(axes[:len(panels)]):
        if k + ncols >= len(panels) and not ax.get_subplotspec().is_last_row():  # nothing below: label x here
            ax.xaxis.set_tick_params(labelbottom=True)
            ax.set_xlabel("x [m]")
    for ax in axes[len(panels):]:
        ax.set_axis_off()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 8), fontsize="small")
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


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


Band = Literal["minmax", "sd"]
FIG3_FIELDS = ("safety_margin", "lambda2", "lambda2_min_subgroup", "perturbation", "task_distance")
"""The ``MetricsRow`` fields Fig. 3 plots: (a), (b) global and min subgroup, (c), (d)."""


def seed_bands(runs: Sequence[Sequence[MetricsRow]], field: str, band: Band = "minmax"
               ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(steps, mean, low, high) of one metrics field over several runs (seeds), on the steps every run has:
    the mean over runs, and the band min..max over runs (``minmax``) or mean -+ the sample standard deviation
    (``sd``; ddof 1, zero width for one run)."""
    if not runs:
        raise ValueError("seed_bands: no run")
    common = set.intersection(*({r.step for r in rows} for rows in runs))
    steps = np.asarray(sorted(common), dtype=np.int64)
    values = np.asarray([[getattr(r, field) for r in rows if r.step in common] for rows in runs],
                        dtype=np.float64).reshape(len(runs), steps.size)
    mean = values.mean(axis=0)
    if band == "minmax":
        return steps, mean, values.min(axis=0), values.max(axis=0)
    sd = values.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros_like(mean)
    return steps, mean, mean - sd, mean + sd


def fig3_bands(runs: Mapping[str, Sequence[Sequence[MetricsRow]]], path: Path | str, title: str = "",
               band: Band = "minmax", dpi: int = GRID_DPI, colours: Mapping[str, str] | None = None) -> Path:
    """Fig. 3 over seeds: per label (one colour each) the mean over its runs as a line and the band of
    ``seed_bands`` shaded; (a) safety margin with a zero line, (b) lambda2 (solid) and min subgroup lambda2
    (dashed), (c) control perturbation, (d) mean task distance. The legend (labels and run counts) is drawn
    once, below the panels. ``colours``: a matplotlib colour per label (default: C0, C1, ... in order)."""
    fig = Figure(figsize=(11.0, 8.0), dpi=dpi, layout="constrained")
    (a, b), (c, d) = fig.subplots(2, 2, sharex=True)
    plots = ((a, "safety_margin", "-"), (b, "lambda2", "-"), (b, "lambda2_min_subgroup", "--"),
             (c, "perturbation", "-"), (d, "task_distance", "-"))
    for k, (label, seeds) in enumerate(runs.items()):
        if not seeds:
            continue
        colour = (colours or {}).get(label, f"C{k % 10}")
        for ax, field, style in plots:
            steps, mean, lo, hi = seed_bands(seeds, field, band)
            ax.plot(steps, mean, color=colour, linestyle=style, linewidth=1.0,
                    label=f"{label} ({len(seeds)} run{'s' if len(seeds) != 1 else ''})"
                    if field == "safety_margin" else None)
            if len(seeds) > 1:
                ax.fill_between(steps, lo, hi, color=colour, alpha=0.15, linewidth=0)
    a.axhline(0.0, color="black", linewidth=0.8)
    what = "min-max over seeds" if band == "minmax" else "mean ± sd over seeds"
    panels = ((a, "(a) safety margin [m]"), (b, "(b) algebraic connectivity λ₂ (solid global, dashed min subgroup)"),
              (c, "(c) control perturbation [(m/s)²]"), (d, "(d) mean distance to task [m]"))
    for ax, name in panels:
        ax.set_title(name, fontsize="medium")
        ax.grid(True, linewidth=0.3, alpha=0.5)
    c.set_xlabel("step")
    d.set_xlabel("step")
    handles, labels = a.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 5), fontsize="small",
                   title=f"line: mean over seeds; band: {what}", title_fontsize="small")
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)
