"""How routing grows with the map's resolution and the crowd: the bundled school redrawn at finer cells.

Each floor is measured in a fresh process, so its peak resident memory is its own:

- start-up: load the floorplan YAML, build the people-sized grid and its graph, the density
  kernel and the planner, and compute a first field (compiled code comes from numba's cache);
- one update per crowd size, by stage: the density map of everyone, the cost-to-go field,
  and every person's path read off it (median over the repeats), on the wall clock or the
  process's CPU clock (closer to the one-core cost on a shared machine).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from evac.density import kernel_for, node_density
from evac.floorplan.bundled import school
from evac.floorplan.io import load, save
from evac.routing.bench import Clock, random_agents
from evac.routing.field import compute_field
from evac.routing.plans import plans_from_field
from evac.routing.resolution import people_grid

STAGES = ("density", "field", "paths")
"""The stages of one update, in order."""


@dataclass(frozen=True, kw_only=True)
class GrowthPoint:
    """One (floor, crowd) measurement.

    Attributes:
        resolution_m: cell size of the floorplan as loaded, metres.
        cells: cells of the floorplan as loaded.
        people_cells: cells of its people-sized grid (free or not).
        agents: people routed.
        startup_s: seconds from the YAML file to the first field (same for every crowd on a floor).
        stage_s: median seconds of each of :data:`STAGES`.
        update_s: median seconds of the whole update.
        peak_rss_mb: peak resident memory of the floor's process, MiB (after all its crowds).
    """

    resolution_m: float
    cells: int
    people_cells: int
    agents: int
    startup_s: float
    stage_s: dict[str, float]
    update_s: float
    peak_rss_mb: float

    def to_json(self) -> dict:
        """The record as plain JSON."""
        return asdict(self)


def measure_floor(resolution_m: float, agents: list[int], repeats: int,
                  clock: Clock = Clock.WALL) -> list[GrowthPoint]:
    """Measure the school drawn at ``resolution_m`` for every crowd size (in this process; start-up on the
    wall clock, the stages on ``clock``)."""
    with tempfile.TemporaryDirectory() as folder:
        path = save(school(resolution_m), Path(folder) / "map.yaml")
        started = time.perf_counter()
        plan = load(path)
        people = people_grid(plan)
        kernel = kernel_for(people.plan)
        field = compute_field(people.graph, None)
        startup_s = time.perf_counter() - started
    del field
    rows = []
    for n in agents:
        xy = random_agents(plan, n, seed=n)
        starts = people.graph.node_at(xy)
        samples = np.array([_update(people.graph, kernel, xy, starts, clock) for _ in range(repeats + 1)])[1:]
        stage = np.median(samples, axis=0)
        rows.append(dict(agents=n, stage_s=dict(zip(STAGES, map(float, stage))),
                         update_s=float(np.median(samples.sum(axis=1)))))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return [GrowthPoint(resolution_m=resolution_m, cells=int(np.prod(plan.shape)),
                        people_cells=int(np.prod(people.plan.shape)), startup_s=startup_s,
                        peak_rss_mb=peak_mb, **row) for row in rows]


def _update(graph, kernel, xy: np.ndarray, starts: np.ndarray, clock: Clock) -> tuple[float, float, float]:
    """Seconds of the three stages of one update."""
    t0 = clock.now()
    density = node_density(kernel, xy)
    t1 = clock.now()
    field = compute_field(graph, density)
    t2 = clock.now()
    plans_from_field(field, starts)
    return t1 - t0, t2 - t1, clock.now() - t2


def run_growth(resolutions_m: list[float], agents: list[int], *, repeats: int = 5,
               clock: Clock = Clock.WALL) -> list[GrowthPoint]:
    """Measure every floor in its own fresh process (``spawn``), finest last."""
    points: list[GrowthPoint] = []
    context = mp.get_context("spawn")
    for resolution in sorted(resolutions_m, reverse=True):
        with context.Pool(1) as pool:
            points += pool.apply(measure_floor, (resolution, agents, repeats, clock))
    return points


def growth_table(points: list[GrowthPoint]) -> str:
    """A Markdown row per (floor, crowd): cells, start-up, stage and update milliseconds, peak memory."""
    lines = ["| cells | cell (m) | people-grid cells | start-up (s) | people | density (ms) | field (ms) "
             "| paths (ms) | update (ms) | peak RSS (MiB) |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for p in points:
        stage = " | ".join(f"{p.stage_s[s] * 1e3:.1f}" for s in STAGES)
        lines.append(f"| {p.cells:,} | {p.resolution_m:g} | {p.people_cells:,} | {p.startup_s:.2f} | {p.agents:,} "
                     f"| {stage} | {p.update_s * 1e3:.1f} | {p.peak_rss_mb:.0f} |")
    return "\n".join(lines)
