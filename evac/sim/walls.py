"""Walls of a floorplan for continuous-space agents: exact distance to wall cells and push-out.

Every non-free cell (and everything off the grid) is a solid square. A disc of
radius r at ``xy`` touches a wall when the closest point of a nearby wall square
is nearer than r; :meth:`WallMap.push_out` moves it out along that direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from evac.floorplan.model import Floorplan


@dataclass
class WallMap:
    """Solid wall squares of a floorplan.

    Arguments:
        plan: the floorplan.
    """

    plan: Floorplan
    _solid: np.ndarray = field(init=False, repr=False)
    _pad: int = field(init=False, default=3, repr=False)
    _near: dict[float, np.ndarray] = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._solid = np.pad(~self.plan.free, self._pad, constant_values=True)

    def _reach_cells(self, reach_m: float) -> int:
        """How many cells away a square can be and still lie within ``reach_m``."""
        return min(int(np.ceil(reach_m / self.plan.resolution)), self._pad)

    def _offsets(self, reach_m: float) -> np.ndarray:
        """(k, 2) cell offsets (drow, dcol) of every square that can lie within ``reach_m``."""
        d = np.arange(-self._reach_cells(reach_m), self._reach_cells(reach_m) + 1)
        return np.stack(np.meshgrid(d, d, indexing="ij"), axis=-1).reshape(-1, 2)

    def _nearest_points(self, xy: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (N, K, 2) of the squares at ``offsets`` (K, 2) from each point's cell, and
        whether each square is solid (N, K)."""
        res = self.plan.resolution
        row, col = self.plan.world_to_cell(xy)
        row = row[:, None] + offsets[None, :, 0]
        col = col[:, None] + offsets[None, :, 1]
        limit = np.array(self._solid.shape) - 1
        solid = self._solid[np.minimum(np.maximum(row + self._pad, 0), limit[0]),
                            np.minimum(np.maximum(col + self._pad, 0), limit[1])]
        corner = self.plan.cell_corner(row, col)
        left, bottom = corner[..., 0], corner[..., 1]
        nearest = np.stack([np.minimum(np.maximum(xy[:, None, 0], left), left + res),
                            np.minimum(np.maximum(xy[:, None, 1], bottom), bottom + res)], axis=-1)
        return nearest, solid

    def wall_distance(self, xy: np.ndarray, *, reach_m: float = 1.0) -> np.ndarray:
        """Distance (m) from each point to the nearest wall square, capped at about ``reach_m``."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        nearest, solid = self._nearest_points(xy, self._offsets(reach_m))
        dist = np.linalg.norm(xy[:, None, :] - nearest, axis=-1)
        return np.where(solid, dist, np.inf).min(axis=1)

    def _near_walls(self, radius: float) -> np.ndarray:
        """(rows, cols) True where a wall square lies within the offsets reached by ``radius``."""
        k = self._reach_cells(radius)
        near = ndimage.maximum_filter(self._solid, size=2 * k + 1, mode="nearest")
        return near[self._pad:-self._pad, self._pad:-self._pad]

    def push_out(self, xy: np.ndarray, radius: float, *, passes: int = 3) -> np.ndarray:
        """Move discs of ``radius`` out of the wall squares they overlap.

        Each pass moves every disc out of the square it overlaps most; corners
        settle over the passes.

        Arguments:
            xy: (N, 2) disc centres, each inside a free cell.
            radius: disc radius in metres.
            passes: number of passes.
        Returns:
            (N, 2) corrected centres.
        """
        xy = np.array(xy, dtype=float)
        if radius not in self._near:
            self._near[radius] = self._near_walls(radius)
        row, col = self.plan.world_to_cell(xy)
        rows, cols = self.plan.shape
        near = np.flatnonzero(self._near[radius][np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)])
        sub = xy[near]
        offsets = self._offsets(radius)
        offsets = offsets[offsets.any(axis=1)]
        for _ in range(passes):
            nearest, solid = self._nearest_points(sub, offsets)
            away = sub[:, None, :] - nearest
            dist = np.sqrt(away[..., 0] ** 2 + away[..., 1] ** 2)
            depth = np.where(solid & (dist > 1e-12), radius - dist, 0.0)
            worst = depth.argmax(axis=1)
            take = np.arange(len(sub))
            gap = np.maximum(depth[take, worst], 0.0)
            sub += away[take, worst] * (gap / np.maximum(dist[take, worst], 1e-12))[:, None]
        xy[near] = sub
        return xy

    def free_fraction(self, radius_m: float) -> np.ndarray:
        """(rows, cols) share of a disc of ``radius_m`` around each cell centre that is walkable."""
        k = int(np.ceil(radius_m / self.plan.resolution))
        d = np.arange(-k, k + 1) * self.plan.resolution
        disc = (np.hypot(*np.meshgrid(d, d)) <= radius_m).astype(float)
        share = ndimage.convolve(self.plan.free.astype(float), disc, mode="constant", cval=0.0) / disc.sum()
        return np.maximum(share, 1.0 / disc.sum())
