"""Start positions: people sampled without replacement from a jittered lattice of free floor."""

from __future__ import annotations

import numpy as np

from evac.core.errors import EvacError
from evac.floorplan.model import Floorplan
from evac.sim.walls import WallMap


class SpawnError(EvacError):
    """More people asked for than the floor can hold at the required spacing."""


def candidate_positions(plan: Floorplan, *, spacing_m: float = 0.7, wall_clearance_m: float = 0.35) -> np.ndarray:
    """Lattice points on free floor, off exits, at least ``wall_clearance_m`` from any wall.

    Returns:
        (M, 2) world points, ``spacing_m`` apart.
    """
    x0, x1, y0, y1 = plan.extent
    xs = np.arange(x0 + spacing_m / 2, x1, spacing_m)
    ys = np.arange(y0 + spacing_m / 2, y1, spacing_m)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    grid = grid[plan.is_free(grid)]
    row, col = plan.world_to_cell(grid)
    grid = grid[plan.exit_mask()[row, col] < 0]
    walls = WallMap(plan)
    return grid[walls.wall_distance(grid, reach_m=wall_clearance_m + plan.resolution) >= wall_clearance_m]


def sample_starts(plan: Floorplan, agents: int, rng: np.random.Generator, *, spacing_m: float = 0.7,
                  wall_clearance_m: float = 0.35) -> np.ndarray:
    """``agents`` distinct start positions, uniformly over the free floor, jittered inside their lattice cell.

    The jitter keeps neighbours at least ``spacing_m - 0.3`` m apart and every
    point at least ``wall_clearance_m - 0.1`` m from walls, which JuPedSim accepts.

    Raises:
        SpawnError: when fewer lattice points than ``agents`` exist.
    """
    candidates = candidate_positions(plan, spacing_m=spacing_m, wall_clearance_m=wall_clearance_m)
    if agents < 1:
        raise SpawnError(f"need at least one agent, got {agents}")
    if agents > len(candidates):
        raise SpawnError(f"{agents} agents do not fit on {plan.name}: at most {len(candidates)} "
                         f"at {spacing_m} m spacing")
    chosen = candidates[rng.choice(len(candidates), size=agents, replace=False)]
    return chosen + rng.uniform(-0.1, 0.1, size=chosen.shape)


def agents_for_density(plan: Floorplan, density_per_m2: float) -> int:
    """Number of people for a density in persons per square metre of free floor."""
    if not 0.0 < density_per_m2 <= 1.0:
        raise SpawnError(f"density must be in (0, 1] persons/m2, got {density_per_m2}")
    return max(1, int(round(density_per_m2 * plan.free_area_m2)))


def sample_weighted(plan: Floorplan, agents: int, rng: np.random.Generator, *,
                    parts: list[tuple[np.ndarray, float]], spacing_m: float = 0.7,
                    wall_clearance_m: float = 0.35) -> np.ndarray:
    """Start positions with a share of the people in given areas and the rest uniformly over the floor.

    Arguments:
        plan: the floorplan.
        agents: crowd size.
        rng: random numbers.
        parts: ((rows, cols) cell mask, share) per area; ``round(share * agents)`` start in each.
    Raises:
        SpawnError: when an area or the floor has too few lattice points.
    """
    candidates = candidate_positions(plan, spacing_m=spacing_m, wall_clearance_m=wall_clearance_m)
    if agents < 1:
        raise SpawnError(f"need at least one agent, got {agents}")
    row, col = plan.world_to_cell(candidates)
    taken = np.zeros(len(candidates), dtype=bool)
    chosen = []
    for mask, share in parts:
        want = int(round(share * agents))
        pool = np.flatnonzero(mask[row, col] & ~taken)
        if want > len(pool):
            raise SpawnError(f"{want} agents do not fit in an area of {plan.name} holding {len(pool)}")
        pick = rng.choice(pool, size=want, replace=False)
        taken[pick] = True
        chosen.append(pick)
    rest = agents - sum(len(c) for c in chosen)
    pool = np.flatnonzero(~taken)
    if rest > len(pool):
        raise SpawnError(f"{agents} agents do not fit on {plan.name}")
    chosen.append(rng.choice(pool, size=rest, replace=False))
    points = candidates[np.concatenate(chosen)]
    return points + rng.uniform(-0.1, 0.1, size=points.shape)
