"""Positions in metres -> fractional people counts per free cell (bilinear splat).

Each person's unit weight is shared among the four cell centres around them,
bilinearly, so the density map moves smoothly with sub-cell motion. Shares that
would land in a wall, off the map, or on a diagonal cell cut off by walls are
dropped and the rest renormalised, so a person near a wall adds nothing behind it.
People standing in a wall or off the map are ignored.
"""

from __future__ import annotations

import numpy as np

from evac.floorplan.model import Floorplan

CORNERS = np.array([(0, 0), (0, 1), (1, 0), (1, 1)])


def splat_counts(plan: Floorplan, node_of_cell: np.ndarray, positions_xy: np.ndarray,
                 *, weights: np.ndarray | None = None) -> np.ndarray:
    """People per node (fractional) for world positions.

    Arguments:
        plan: the floorplan.
        node_of_cell: (rows, cols) node index per cell, -1 in walls.
        positions_xy: (N, 2) world metres.
        weights: (N,) weight per person (1 by default; e.g. fading with report age).

    Returns:
        (n_nodes,) float counts; their sum is the total weight of people on free cells.
    """
    xy = np.asarray(positions_xy, dtype=float).reshape(-1, 2)
    weight = np.ones(len(xy)) if weights is None else np.asarray(weights, dtype=float)
    n_nodes = int(node_of_cell.max()) + 1
    rows, cols = plan.shape
    own_r, own_c = plan.world_to_cell(xy)
    on_floor = plan.in_bounds(own_r, own_c)
    on_floor[on_floor] = node_of_cell[own_r[on_floor], own_c[on_floor]] >= 0
    xy, weight, own_r, own_c = xy[on_floor], weight[on_floor], own_r[on_floor], own_c[on_floor]
    frow = rows - 0.5 - (xy[:, 1] - plan.origin[1]) / plan.resolution
    fcol = (xy[:, 0] - plan.origin[0]) / plan.resolution - 0.5
    r0, c0 = np.floor(frow).astype(int), np.floor(fcol).astype(int)
    wr, wc = frow - r0, fcol - c0
    rr = r0[:, None] + CORNERS[:, 0]
    cc = c0[:, None] + CORNERS[:, 1]
    share = np.where(CORNERS[:, 0], wr[:, None], 1 - wr[:, None]) * np.where(CORNERS[:, 1], wc[:, None], 1 - wc[:, None])
    node = _node_or_wall(node_of_cell, rr, cc)
    diagonal = (rr != own_r[:, None]) & (cc != own_c[:, None])
    side_a = _node_or_wall(node_of_cell, own_r[:, None], cc) >= 0
    side_b = _node_or_wall(node_of_cell, rr, own_c[:, None]) >= 0
    usable = (node >= 0) & (~diagonal | (side_a & side_b))
    share = np.where(usable, share, 0.0)
    share *= (weight / share.sum(axis=1))[:, None]
    return np.bincount(node[usable], weights=share[usable], minlength=n_nodes)


def _node_or_wall(node_of_cell: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """Node index at (row, col), -1 for walls and cells off the grid."""
    rows, cols = node_of_cell.shape
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    return np.where(inside, node_of_cell[np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)], -1)
