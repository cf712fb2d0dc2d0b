"""The walkable area of a floorplan as a shapely polygon (for JuPedSim)."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box

from evac.floorplan.model import Floorplan, Region


def _row_runs(free_row: np.ndarray) -> list[tuple[int, int]]:
    """Start and end (exclusive) columns of the runs of True in one grid row."""
    padded = np.concatenate([[False], free_row, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2], edges[1::2]))


def walkable_polygon(plan: Floorplan) -> Polygon | MultiPolygon:
    """Union of the free cells as one exact, rectilinear (multi)polygon in world metres.

    Row runs of free cells are merged into boxes first, then unioned; collinear
    vertices are dropped (``simplify(0)``), which keeps the outline exact.
    """
    res = plan.resolution
    rows = plan.shape[0]
    x0, y0 = plan.origin
    boxes = []
    for row in range(rows):
        ytop = y0 + (rows - row) * res
        for c0, c1 in _row_runs(plan.free[row]):
            boxes.append(box(x0 + c0 * res, ytop - res, x0 + c1 * res, ytop))
    return shapely.union_all(boxes).simplify(0.0)


def largest_part(area: Polygon | MultiPolygon) -> Polygon:
    """The largest polygon of a multipolygon (the building; stray free pixels are dropped)."""
    if isinstance(area, Polygon):
        return area
    return max(area.geoms, key=lambda p: p.area)


def region_polygon(region: Region) -> Polygon:
    """A floorplan region (exit or door) as a shapely polygon."""
    return Polygon(np.asarray(region.polygon, dtype=float))
