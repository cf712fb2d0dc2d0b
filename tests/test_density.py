"""Density map: the paper's formula, metres as the distance unit, sub-cell splat, no leak, expiry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evac.density import DensityMap, density_grid, people_per_m2
from evac.density.splat import splat_counts
from evac.floorplan.model import Floorplan, Region


def open_room(*, size_m: float = 20.0, resolution: float = 1.0) -> Floorplan:
    """A walled square room with one exit in the left wall."""
    n = int(round(size_m / resolution))
    free = np.ones((n, n), dtype=bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    exit_rect = np.array([[0, size_m / 2], [resolution, size_m / 2], [resolution, size_m / 2 + resolution],
                          [0, size_m / 2 + resolution]])
    free[n // 2 - 1, 0] = True
    return Floorplan(free=free, resolution=resolution, exits=[Region("W", exit_rect)])


def two_rooms(*, resolution: float = 0.5) -> Floorplan:
    """A 20 m x 10 m floor split by a one-cell wall at x = 10 m with a door at its far end."""
    rows, cols = int(10 / resolution), int(20 / resolution)
    free = np.ones((rows, cols), dtype=bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    wall_col = cols // 2
    free[:, wall_col] = False
    free[1:3, wall_col] = True  # door at the top (y close to 10 m)
    exit_rect = np.array([[0, 5], [resolution, 5], [resolution, 5 + resolution], [0, 5 + resolution]])
    free[rows - 1 - int(5 / resolution), 0] = True
    return Floorplan(free=free, resolution=resolution, exits=[Region("W", exit_rect)])


def brute_force_paper(plan: Floorplan, cells_rc: np.ndarray, *, gamma: float, reach: int) -> np.ndarray:
    """The paper's formula cell by cell: sum over the patch of gamma * N / sqrt(2 pi) * exp(-d^2 / 2)."""
    counts = np.zeros(plan.shape)
    np.add.at(counts, (cells_rc[:, 0], cells_rc[:, 1]), 1.0)
    rho = np.zeros(plan.shape)
    rows, cols = plan.shape
    for r in range(rows):
        for c in range(cols):
            if not plan.free[r, c]:
                continue
            for dr in range(-reach, reach + 1):
                for dc in range(-reach, reach + 1):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols:
                        d = plan.resolution * math.hypot(dr, dc)
                        rho[r, c] += gamma * counts[rr, cc] / math.sqrt(2 * math.pi) * math.exp(-d * d / 2)
    return rho


def test_matches_paper_formula_in_open_space():
    plan = open_room(size_m=20, resolution=1.0)
    rng = np.random.default_rng(3)
    cells = rng.integers(3, 17, size=(40, 2))  # two cells clear of the walls: no sight line is blocked
    xy = plan.cell_to_world(cells[:, 0], cells[:, 1])
    got = density_grid(plan, xy, gamma=5.0, radius_m=2.0)
    want = brute_force_paper(plan, cells, gamma=5.0, reach=2)
    inner = np.zeros(plan.shape, dtype=bool)
    inner[1:-1, 1:-1] = True
    np.testing.assert_allclose(got[inner], want[inner], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("resolution", [1.0, 0.5, 0.25])
def test_distance_unit_is_metres(resolution):
    plan = open_room(size_m=12, resolution=resolution)
    centre = np.array([[6.0 + resolution / 2, 6.0 + resolution / 2]])
    grid = density_grid(plan, centre, gamma=5.0)
    peak = 5.0 / math.sqrt(2 * math.pi)
    row, col = plan.world_to_cell(centre[0])
    one_metre = plan.world_to_cell(centre[0] + [1.0, 0.0])
    assert grid[row, col] == pytest.approx(peak, rel=1e-12)
    assert grid[one_metre] == pytest.approx(peak * math.exp(-0.5), rel=1e-12)


def test_sub_cell_splat_keeps_position_and_mass():
    plan = open_room(size_m=10, resolution=1.0)
    xy = np.array([[4.3, 5.8], [6.71, 3.2]])
    counts = splat_counts(plan, np.where(plan.free, np.cumsum(plan.free).reshape(plan.shape) - 1, -1), xy)
    assert counts.sum() == pytest.approx(2.0)
    node_xy = plan.cell_to_world(*np.nonzero(plan.free))
    assert (counts @ node_xy) / 2 == pytest.approx(xy.mean(axis=0))


def test_density_moves_smoothly_with_sub_cell_motion():
    plan = open_room(size_m=10, resolution=1.0)
    a = density_grid(plan, np.array([[5.5, 5.5]]))
    b = density_grid(plan, np.array([[5.6, 5.5]]))
    assert 0 < np.abs(a - b).max() < 0.2 * a.max()


def test_no_density_leaks_through_a_wall():
    plan = two_rooms(resolution=0.5)
    rng = np.random.default_rng(0)
    crowd = np.column_stack([rng.uniform(7.5, 9.7, 200), rng.uniform(1.0, 6.0, 200)])  # hugging the wall
    grid = density_grid(plan, crowd)
    right = plan.cell_to_world(np.zeros(plan.shape[1], dtype=int), np.arange(plan.shape[1]))[:, 0] > 10.0
    assert grid[:, ~right].max() > 10.0
    assert np.all(grid[:, right] == 0.0)  # the door (y > 8.5 m) is beyond the kernel's 2 m reach
    cells = np.column_stack(plan.world_to_cell(crowd))
    unmasked = brute_force_paper(plan, cells, gamma=5.0, reach=4)
    assert unmasked[:, right].max() > 1.0  # the paper's plain patch would leak here


def test_people_per_m2_of_a_uniform_crowd():
    plan = open_room(size_m=40, resolution=0.5)
    cells = np.argwhere(plan.free)
    xy = plan.cell_to_world(cells[:, 0], cells[:, 1])
    per_cell = 1.0  # one person per 0.25 m^2 cell = 4 people/m^2
    grid = density_grid(plan, xy, radius_m=4.0)
    centre = plan.world_to_cell(np.array([20.0, 20.0]))
    assert people_per_m2(grid[centre]) == pytest.approx(per_cell / plan.resolution**2, rel=0.01)


def test_reports_fade_then_expire():
    plan = open_room(size_m=10, resolution=1.0)
    live = DensityMap(plan, max_age_s=4.0, hold_s=2.0)
    live.report("a", (5.5, 5.5), t=0.0)
    live.report("b", (1.5, 8.5), t=0.0)
    version = live.version
    full = live.grid(t=1.0)
    peak = 5.0 / math.sqrt(2 * math.pi)
    cell = plan.world_to_cell(np.array([5.5, 5.5]))
    assert full[cell] == pytest.approx(peak)
    assert live.grid(t=3.0)[cell] == pytest.approx(peak / 2)  # halfway through the fade
    live.report("b", (1.5, 8.5), t=4.5)  # b is fresh, a has expired
    grid = live.grid(t=4.5)
    assert grid[cell] == 0.0
    assert len(live) == 1 and live.version > version
    live.remove("b")
    assert live.grid(t=4.5).max() == 0.0 and len(live) == 0


def test_positions_in_walls_or_outside_are_ignored():
    plan = open_room(size_m=10, resolution=1.0)
    grid = density_grid(plan, np.array([[0.5, 0.5], [-3.0, 2.0], [50.0, 50.0]]))
    assert grid.max() == 0.0
