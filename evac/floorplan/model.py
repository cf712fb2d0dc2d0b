"""The floorplan model: an occupancy grid in the world frame, with exits and doors.

World frame: metres, x right, y up. The grid is stored as the image is, row 0
at the top; ``origin`` is the world position of the lower-left corner of the
lower-left pixel (ROS map_server convention), so converting between cells and
world coordinates flips y.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.path import Path as PolygonPath
from scipy import ndimage

from evac.core import geometry
from evac.core.errors import EvacError


class FloorplanError(EvacError):
    """A floorplan file that cannot be loaded or does not make sense."""


@dataclass(frozen=True)
class Region:
    """A named area of the floor (an exit or a door) as a polygon in world metres.

    Arguments:
        name: label shown to users ("A", "door 3", ...).
        polygon: (N, 2) vertices in world metres, N >= 3.
    """

    name: str
    polygon: np.ndarray

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds ``(xmin, ymin, xmax, ymax)``."""
        lo, hi = self.polygon.min(axis=0), self.polygon.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @property
    def centre(self) -> np.ndarray:
        """The polygon's vertex mean, in world metres."""
        return self.polygon.mean(axis=0)


@dataclass
class Floorplan:
    """An occupancy grid with exits, in the world (floorplan) frame.

    Arguments:
        free: (rows, cols) bool, True where people can walk; row 0 is the top.
        resolution: metres per cell.
        origin: world (x, y) of the lower-left corner of the grid.
        exits: exit regions; people leave the building there.
        doors: optional door regions (openings in walls, used for rendering).
        name: a short label, by default the YAML file's stem.
        source: the YAML file it was loaded from, if any.
    """

    free: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    exits: list[Region] = field(default_factory=list)
    doors: list[Region] = field(default_factory=list)
    name: str = "floorplan"
    source: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(rows, cols)``."""
        return self.free.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """World extent ``(width, height)`` in metres."""
        rows, cols = self.shape
        return cols * self.resolution, rows * self.resolution

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World bounds ``(xmin, xmax, ymin, ymax)``, as matplotlib's ``imshow`` wants."""
        width, height = self.size_m
        x0, y0 = self.origin
        return x0, x0 + width, y0, y0 + height

    @property
    def free_area_m2(self) -> float:
        """Walkable floor area in square metres."""
        return float(self.free.sum()) * self.resolution**2

    def world_to_cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer (row, col) of the cells containing world points ``xy`` (..., 2).

        Points outside the grid get indices outside ``[0, rows) x [0, cols)``;
        check with :meth:`in_bounds`.
        """
        return geometry.world_to_cell(xy, self.origin, self.resolution, self.shape[0])

    def cell_to_world(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """World (x, y) of cell centres, shape (..., 2)."""
        return geometry.cell_to_world(row, col, self.origin, self.resolution, self.shape[0])

    def cell_corner(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """World (x, y) of the lower-left corners of cells, shape (..., 2); grid line ``r`` is the
        top edge of row ``r``, so ``cell_corner(r - 1, c)`` is where lines r and c cross."""
        return geometry.cell_corner(row, col, self.origin, self.resolution, self.shape[0])

    def in_bounds(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """True where (row, col) lies inside the grid."""
        rows, cols = self.shape
        return (row >= 0) & (row < rows) & (col >= 0) & (col < cols)

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """True where world points lie in walkable cells (False outside the map)."""
        row, col = self.world_to_cell(xy)
        inside = self.in_bounds(row, col)
        out = np.zeros(inside.shape, dtype=bool)
        out[inside] = self.free[row[inside], col[inside]]
        return out

    def region_cells(self, region: Region) -> np.ndarray:
        """Bool mask of the free cells whose footprint overlaps ``region``."""
        eps = 1e-9  # an edge lying on a cell border does not pull in the next cell
        xmin, ymin, xmax, ymax = region.bounds
        (r0, r1), (c0, c1) = self.world_to_cell(
            np.array([[xmin + eps, ymax - eps], [xmax - eps, ymin + eps]])
        )
        rows, cols = self.shape
        r0, r1, c0, c1 = max(r0, 0), min(r1, rows - 1), max(c0, 0), min(c1, cols - 1)
        mask = np.zeros(self.shape, dtype=bool)
        if r0 > r1 or c0 > c1:
            return mask
        rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        if not _is_axis_aligned_rect(region.polygon):
            centres = self.cell_to_world(rr, cc).reshape(-1, 2)
            inside = PolygonPath(region.polygon).contains_points(centres).reshape(rr.shape)
            if inside.any():  # else the polygon is thinner than a cell: keep its bounds' cells
                rr, cc = rr[inside], cc[inside]
        mask[rr, cc] = True
        return mask & self.free

    def exit_mask(self) -> np.ndarray:
        """(rows, cols) int array: index of the exit a free cell belongs to, or -1."""
        labels = np.full(self.shape, -1, dtype=int)
        for index, region in enumerate(self.exits):
            labels[self.region_cells(region) & (labels < 0)] = index
        return labels

    def exit_names(self) -> list[str]:
        """Exit names in file order."""
        return [e.name for e in self.exits]

    def checksum(self) -> str:
        """SHA-256 over grid, resolution, origin and exits: identifies the floor a map belongs to."""
        digest = hashlib.sha256()
        digest.update(np.ascontiguousarray(self.free).tobytes())
        digest.update(np.array([*self.shape, self.resolution, *self.origin], dtype=float).tobytes())
        for region in self.exits:
            digest.update(region.name.encode())
            digest.update(np.ascontiguousarray(region.polygon, dtype=float).tobytes())
        return digest.hexdigest()


def room_labels(plan: Floorplan, closed: np.ndarray) -> np.ndarray:
    """Connected free areas (4-connected) once the ``closed`` cells (e.g. doors) are shut; -1 elsewhere.

    Returns:
        (rows, cols) int32 labels 0, 1, ... per area.
    """
    labels, _ = ndimage.label(plan.free & ~closed)
    return labels.astype(np.int32) - 1


def room_areas(plan: Floorplan) -> tuple[np.ndarray, np.ndarray]:
    """Label the rooms: free components that do not touch an exit once door cells are closed.

    Returns:
        ``(labels, room_ids)``: the (rows, cols) component labels and the ids that are rooms.
    """
    doors = np.zeros(plan.shape, dtype=bool)
    for door in plan.doors:
        doors |= plan.region_cells(door)
    labels = room_labels(plan, doors) + 1
    with_exit = np.unique(labels[plan.exit_mask() >= 0])
    rooms = np.setdiff1d(np.arange(1, labels.max() + 1), with_exit)
    return labels, rooms


def _is_axis_aligned_rect(polygon: np.ndarray) -> bool:
    """True for a 4-vertex polygon whose edges are parallel to the axes."""
    if len(polygon) != 4:
        return False
    edges = np.roll(polygon, -1, axis=0) - polygon
    return bool(np.all(np.isclose(edges, 0.0).any(axis=1)))
