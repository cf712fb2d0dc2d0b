"""A small drawing API for making floorplans: walls, rooms, doors and exits in metres."""

from __future__ import annotations

import numpy as np

from evac.floorplan.model import Floorplan, Region


class Sketch:
    """Draws a floorplan on a grid; every coordinate is in world metres.

    Arguments:
        width: world extent in x (m).
        height: world extent in y (m).
        resolution: metres per cell.
        wall: default wall thickness (m).
    """

    def __init__(self, *, width: float, height: float, resolution: float, wall: float = 0.5):
        self.resolution = resolution
        self.wall_thickness = wall
        rows, cols = round(height / resolution), round(width / resolution)
        self.plan = Floorplan(free=np.ones((rows, cols), dtype=bool), resolution=resolution)
        self.outline(0.0, 0.0, width, height)

    def fill(self, x0: float, y0: float, x1: float, y1: float, *, free: bool) -> None:
        """Set every cell whose centre lies in the rectangle to free or wall."""
        rows, cols = self.plan.shape
        x = self.plan.cell_to_world(np.zeros(cols, dtype=int), np.arange(cols))[:, 0]
        y = self.plan.cell_to_world(np.arange(rows), np.zeros(rows, dtype=int))[:, 1]
        in_rows, in_cols = np.flatnonzero((y >= y0) & (y <= y1)), np.flatnonzero((x >= x0) & (x <= x1))
        self.plan.free[np.ix_(in_rows, in_cols)] = free

    def wall(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """An axis-aligned wall along the segment (x0, y0)-(x1, y1)."""
        half = self.wall_thickness / 2
        self.fill(min(x0, x1) - half, min(y0, y1) - half, max(x0, x1) + half, max(y0, y1) + half, free=False)

    def outline(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """The four walls of a rectangle whose wall centre lines pass through its corners."""
        half = self.wall_thickness / 2
        for a, b in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
            xa, ya = np.clip(a, [x0 + half, y0 + half], [x1 - half, y1 - half])
            xb, yb = np.clip(b, [x0 + half, y0 + half], [x1 - half, y1 - half])
            self.wall(xa, ya, xb, yb)

    def opening(self, x0: float, y0: float, x1: float, y1: float) -> Region:
        """Clear wall cells in the rectangle; returns it as a region."""
        self.fill(x0, y0, x1, y1, free=True)
        return Region(name="", polygon=np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float))

    def door(self, name: str, x: float, y: float, *, along: str, width: float = 1.5) -> None:
        """A door of ``width`` centred at (x, y) in a wall running ``along`` "x" or "y"."""
        half_w, half_t = width / 2, self.wall_thickness / 2 + 1e-6
        if along == "x":
            region = self.opening(x - half_w, y - half_t, x + half_w, y + half_t)
        else:
            region = self.opening(x - half_t, y - half_w, x + half_t, y + half_w)
        self.plan.doors.append(Region(name=name, polygon=region.polygon))

    def exit(self, name: str, x0: float, y0: float, x1: float, y1: float) -> None:
        """An exit: an opening in the outer wall, recorded as an exit region."""
        region = self.opening(x0, y0, x1, y1)
        self.plan.exits.append(Region(name=name, polygon=region.polygon))

    def finish(self, name: str) -> Floorplan:
        """The drawn floorplan."""
        self.plan.name = name
        return self.plan
