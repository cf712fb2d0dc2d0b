"""Pictures: a floor with walls, density heatmap, routes and exits; the routing benchmark's chart."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from evac.floorplan.model import Floorplan  # noqa: E402
from evac.routing.bench import BenchResult  # noqa: E402
from evac.routing.growth import STAGES, GrowthPoint  # noqa: E402
from evac.routing.planners import Algorithm  # noqa: E402
from evac.routing.route import Route  # noqa: E402

WALL_RGBA = (0.15, 0.15, 0.15, 1.0)


def draw_floor(ax: plt.Axes, plan: Floorplan, *, density: np.ndarray | None = None,
               routes: Sequence[Route] = (), agents_xy: np.ndarray | None = None) -> None:
    """Draw walls, the density heatmap, routes and exits onto ``ax`` in world metres."""
    walls = np.zeros((*plan.shape, 4))
    walls[~plan.free] = WALL_RGBA
    if density is not None and np.any(density > 0):
        shown = np.ma.masked_where(~plan.free | (density <= 0), density)
        image = ax.imshow(shown, extent=plan.extent, cmap="inferno_r", interpolation="nearest", alpha=0.85)
        ax.figure.colorbar(image, ax=ax, shrink=0.8, label="density (paper's units)")
    ax.imshow(walls, extent=plan.extent, interpolation="nearest")
    colours = plt.get_cmap("tab10")
    exit_colour = {e.name: colours(k % 10) for k, e in enumerate(plan.exits)}
    for route in routes:
        ax.plot(route.path[:, 0], route.path[:, 1], color=exit_colour.get(route.exit, "k"), lw=0.8, alpha=0.7)
    if agents_xy is not None and len(agents_xy):
        ax.scatter(agents_xy[:, 0], agents_xy[:, 1], s=4, c="tab:blue", zorder=3, label="people")
    for region in plan.exits:
        ax.add_patch(Polygon(region.polygon, closed=True, color=exit_colour[region.name], zorder=4))
        cx, cy = region.centre
        ax.annotate(region.name, (cx, cy), fontsize=11, weight="bold", color=exit_colour[region.name],
                    xytext=(0, 0), textcoords="offset points", ha="center", va="center", zorder=5,
                    bbox={"boxstyle": "round", "fc": "white", "ec": exit_colour[region.name]})
    ax.set_xlim(plan.extent[0], plan.extent[1])
    ax.set_ylim(plan.extent[2], plan.extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def render_png(plan: Floorplan, *, density: np.ndarray | None = None, routes: Sequence[Route] = (),
               agents_xy: np.ndarray | None = None, title: str | None = None,
               out: str | Path | None = None, size_in: float = 8.0, dpi: int = 110) -> bytes:
    """A PNG of the floor with density, routes and exits.

    Arguments:
        plan: the floorplan.
        density: (rows, cols) density grid, or None.
        routes: routes to draw, coloured by exit.
        agents_xy: (N, 2) people to mark, or None.
        title: figure title.
        out: also write the PNG there (parent folders are created).

    Returns:
        the PNG bytes.
    """
    fig, ax = plt.subplots(figsize=(size_in, size_in * plan.size_m[1] / plan.size_m[0] + 0.6))
    try:
        draw_floor(ax, plan, density=density, routes=routes, agents_xy=agents_xy)
        if title:
            ax.set_title(title)
        fig.tight_layout()
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    data = buffer.getvalue()
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(data)
    return data


def plot_benchmark(results: list[BenchResult], out: str | Path, *, title: str = "") -> Path:
    """Log-scale run time vs agents, one panel with and one without density (as the paper's Fig. 9)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    colours = {a.value: plt.get_cmap("tab10")(k) for k, a in enumerate(Algorithm)}
    for ax, use_density in zip(axes, (True, False)):
        for algorithm in Algorithm:
            for n_workers in sorted({r.workers for r in results}):
                rows = sorted((r for r in results if r.algorithm == algorithm.value and r.workers == n_workers
                               and r.density == use_density), key=lambda r: r.agents)
                if rows:
                    ax.plot([r.agents for r in rows], [r.seconds_median for r in rows], marker="o",
                            color=colours[algorithm.value], ls="-" if n_workers == 1 else "--",
                            label=f"{algorithm.value}, {n_workers} worker{'s' if n_workers > 1 else ''}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("agents")
        ax.set_title(("with" if use_density else "without") + " density")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("seconds per update (median)")
    axes[1].legend(fontsize=8, loc="upper left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)


def plot_growth(points: list[GrowthPoint], out: str | Path) -> Path:
    """Log-log growth with the map's cells: update time per crowd size (and its stages for the largest
    crowd), start-up time and peak memory."""
    fig, (ax, side) = plt.subplots(1, 2, figsize=(10, 4))
    crowds = sorted({p.agents for p in points})
    for k, n in enumerate(crowds):
        rows = sorted((p for p in points if p.agents == n), key=lambda p: p.cells)
        ax.plot([p.cells for p in rows], [p.update_s * 1e3 for p in rows], marker="o", color=f"C{k}",
                label=f"update, {n:,} people")
    largest = sorted((p for p in points if p.agents == crowds[-1]), key=lambda p: p.cells)
    for style, stage in zip((":", "-.", "--"), STAGES):
        ax.plot([p.cells for p in largest], [p.stage_s[stage] * 1e3 for p in largest], ls=style, color="grey",
                label=f"{stage}, {crowds[-1]:,} people")
    ax.set_ylabel("ms per update (median)")
    floors = sorted({(p.cells, p.startup_s, p.peak_rss_mb) for p in points})
    side.plot([f[0] for f in floors], [f[1] for f in floors], marker="o", color="C3", label="start-up (s)")
    side.plot([f[0] for f in floors], [f[2] / 1024 for f in floors], marker="s", color="C4", label="peak RSS (GiB)")
    for a in (ax, side):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("floorplan cells")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return Path(out)
