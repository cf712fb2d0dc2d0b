"""The routing benchmark, after the paper's Fig. 9: run time vs number of agents per planner.

One timed update = what the server does when the density map changes: build the
density map from every agent's position (when density is on), then plan every
agent's route (paths included). Agents stand on random free cells (seeded).
Each configuration is warmed up once (compiled code, worker start-up) before timing.
The clock is wall time, or with ``Clock.CPU`` the process's own CPU time, which
stays close to the single-core cost on a machine busy with other jobs (only
meaningful in-process, with one worker).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np

from evac.core.progress import progress_bar
from evac.density import kernel_for, node_density
from evac.floorplan.model import Floorplan
from evac.routing.grid import BETA
from evac.routing.planners import Algorithm
from evac.routing.workers import Mode, WorkerPool


class Clock(str, Enum):
    """What a timing measures."""

    WALL = "wall"
    CPU = "cpu"

    def now(self) -> float:
        """The current reading in seconds."""
        return time.perf_counter() if self is Clock.WALL else time.process_time()


@dataclass(frozen=True)
class BenchResult:
    """Timing of one configuration, seconds per update."""

    algorithm: str
    agents: int
    workers: int
    density: bool
    seconds_median: float
    seconds_min: float
    seconds_max: float

    def to_json(self) -> dict:
        """The record with the keys of the benchmark's JSON."""
        return asdict(self)


def random_agents(plan: Floorplan, count: int, *, seed: int = 0) -> np.ndarray:
    """World positions (count, 2) uniformly over the free floor, away from exit cells."""
    rng = np.random.default_rng(seed)
    cells = np.argwhere(plan.free & (plan.exit_mask() < 0))
    pick = cells[rng.integers(len(cells), size=count)]
    jitter = rng.uniform(-0.45, 0.45, size=(count, 2)) * plan.resolution
    return plan.cell_to_world(pick[:, 0], pick[:, 1]) + jitter


def time_update(pool: WorkerPool, xy: np.ndarray, *, algorithm: Algorithm, use_density: bool,
                beta: float = BETA, clock: Clock = Clock.WALL) -> float:
    """Seconds for one update: density map (if on), push to workers, every agent's route."""
    kernel = kernel_for(pool.planner.graph.plan)
    starts = pool.planner.graph.node_at(xy)
    started = clock.now()
    pool.push_density(node_density(kernel, xy) if use_density else None)
    mode = Mode.FIELD if algorithm is Algorithm.FIELD else Mode.PER_USER
    pool.plan(starts, mode=mode, algorithm=algorithm, beta=beta)
    return clock.now() - started


def run_benchmark(plan: Floorplan, *, agents: list[int], workers: list[int], repeats: int = 3,
                  algorithms: list[Algorithm] = list(Algorithm), densities: tuple[bool, ...] = (True, False),
                  seed: int = 0, clock: Clock = Clock.WALL, progress: bool = True) -> list[BenchResult]:
    """Time every (workers, algorithm, density, agents) configuration ``repeats`` times
    (``progress``: a bar on stderr, when it is a terminal)."""
    results: list[BenchResult] = []
    crowd = {n: random_agents(plan, n, seed=seed + n) for n in agents}
    todo = len(workers) * len(algorithms) * len(densities) * len(agents)
    with progress_bar(total=todo, show=progress, desc="bench routing", unit="config", leave=False) as bar:
        for n_workers in workers:
            with WorkerPool(plan, workers=n_workers) as pool:
                for algorithm in algorithms:
                    for use_density in densities:
                        for n in agents:
                            time_update(pool, crowd[n][:2], algorithm=algorithm, use_density=use_density)
                            seconds = [time_update(pool, crowd[n], algorithm=algorithm, use_density=use_density,
                                                   clock=clock) for _ in range(repeats)]
                            results.append(BenchResult(
                                algorithm=algorithm.value, agents=n, workers=n_workers, density=use_density,
                                seconds_median=float(np.median(seconds)), seconds_min=float(np.min(seconds)),
                                seconds_max=float(np.max(seconds))))
                            bar.update()
    return results



def markdown_table(results: list[BenchResult]) -> str:
    """Median milliseconds per update as a Markdown table: a row per (algorithm, density, workers)."""
    agents = sorted({r.agents for r in results})
    cell = {(r.algorithm, r.density, r.workers, r.agents): r.seconds_median for r in results}
    keys = list(dict.fromkeys((r.algorithm, r.density, r.workers) for r in results))
    lines = ["| algorithm | density | workers | " + " | ".join(f"{n} agents" for n in agents) + " |",
             "|---|---|---|" + "---:|" * len(agents)]
    for algorithm, density, workers in keys:
        values = [cell.get((algorithm, density, workers, n)) for n in agents]
        shown = [f"{v * 1e3:.1f}" if v is not None else "" for v in values]
        lines.append(f"| {algorithm} | {'on' if density else 'off'} | {workers} | " + " | ".join(shown) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class ReplanResult:
    """Timing of one advice policy's re-plan, seconds (the process's CPU time: one core).

    Attributes:
        policy: the policy's name.
        agents: crowd size.
        seconds_median, seconds_max: over the timed re-plans.
        changed: exits changed by the timed re-plans (the crowd does not move: 0 for a stable policy).
    """

    policy: str
    agents: int
    seconds_median: float
    seconds_max: float
    changed: int

    def to_json(self) -> dict:
        """The result as a JSON-ready dict."""
        return asdict(self)


def time_replans(plan: Floorplan, *, policies: list[str], agents: list[int], repeats: int = 5,
                 seed: int = 0) -> list[ReplanResult]:
    """CPU time of a re-plan (:meth:`routing.policy.Policy.plan` with everyone's current exit, as the
    server calls it) for crowds on random free cells, after one untimed first plan (compiles, caches fields)."""
    from evac.routing.grid import build_graph
    from evac.routing.policy import LiveState, make_policy

    graph = build_graph(plan)
    rng = np.random.default_rng(seed)
    results = []
    for name in policies:
        policy = make_policy(name, graph)
        for count in agents:
            xy = graph.node_xy(rng.choice(graph.nodes, size=count, replace=False))
            exits = policy.plan(LiveState(xy=xy)).exits
            seconds, changed = [], 0
            for _ in range(repeats):
                start = Clock.CPU.now()
                advice = policy.plan(LiveState(xy=xy, current=exits))
                seconds.append(Clock.CPU.now() - start)
                changed += int(np.count_nonzero(advice.exits != exits))
            results.append(ReplanResult(policy=name, agents=count, seconds_median=float(np.median(seconds)),
                                        seconds_max=float(np.max(seconds)), changed=changed))
    return results
