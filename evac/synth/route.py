"""Walking routes on the floorplan: shortest paths on `routing`'s grid graph that keep off walls,
smoothed into a polyline a person would walk."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csgraph

from evac.core.errors import EvacError
from evac.floorplan.model import Floorplan
from evac.routing.field import compute_field
from evac.routing.grid import GridGraph, build_graph


class RouteError(EvacError):
    """No walkable route between the points asked for."""


@dataclass(frozen=True, kw_only=True)
class RouteConfig:
    """How routes keep away from walls.

    Attributes:
        comfort: clearance (m) below which cells are penalised.
        penalty: density-like penalty of a cell right at a wall (routing's step-cost term).
        smoothing: Gaussian smoothing of the walked polyline (m).
        min_clearance: smoothing is undone where the smoothed line gets closer to a wall (m).
    """

    comfort: float = 0.8
    penalty: float = 12.0
    smoothing: float = 0.5
    min_clearance: float = 0.3


class RoutePlanner:
    """Shortest wall-avoiding paths between world points of one floorplan.

    Arguments:
        plan: the floorplan.
        config: wall-avoidance settings.
    """

    def __init__(self, plan: Floorplan, *, config: RouteConfig = RouteConfig()):
        self.plan = plan
        self.config = config
        self.graph: GridGraph = build_graph(plan)
        self.clearance = ndimage.distance_transform_edt(plan.free) * plan.resolution
        self.penalty = np.clip((config.comfort - self.clearance) / config.comfort, 0.0, 1.0) * config.penalty
        self.adjacency = self.graph.adjacency(self.graph.step_costs(self.penalty, beta=0.5))

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m) to the nearest wall cell for world points (..., 2); 0 off the map."""
        row, col = self.plan.world_to_cell(xy)
        inside = self.plan.in_bounds(row, col)
        out = np.zeros(inside.shape)
        out[inside] = self.clearance[row[inside], col[inside]]
        return out

    def node(self, xy: np.ndarray) -> int:
        """Graph node of a world point, which must be on free floor."""
        node = int(self.graph.node_at(np.asarray(xy, dtype=float)))
        if node < 0:
            raise RouteError(f"point ({xy[0]:.2f}, {xy[1]:.2f}) is not on free floor")
        return node

    def costs_from(self, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes), n) path costs from each node to every node."""
        return csgraph.dijkstra(self.adjacency, directed=True, indices=np.asarray(nodes))

    def path(self, start: int, goal: int) -> np.ndarray:
        """World (x, y) cell centres (k, 2) of the cheapest path from node ``start`` to ``goal``."""
        _, predecessor = csgraph.dijkstra(self.adjacency, directed=True, indices=start,
                                          return_predecessors=True)
        if start != goal and predecessor[goal] < 0:
            raise RouteError("the two points are not connected on the floorplan")
        nodes = [goal]
        while nodes[-1] != start:
            nodes.append(int(predecessor[nodes[-1]]))
        return self.graph.node_xy(np.array(nodes[::-1]))

    def path_to_exit(self, start: int) -> np.ndarray:
        """World (x, y) cell centres of the cheapest path from ``start`` to the nearest exit (routing's field)."""
        field = compute_field(self.graph, self.penalty, beta=0.5)
        walk, length = field.follow(np.array([start]))
        if field.exit_index[start] < 0:
            raise RouteError("no exit can be reached from the start point")
        return self.graph.node_xy(walk[0, : length[0]])

    def smooth(self, polyline: np.ndarray, *, step: float = 0.05) -> np.ndarray:
        """Resample a polyline every ``step`` m and round its corners, staying clear of walls."""
        dense = resample(polyline, step)
        if len(dense) < 3:
            return dense
        sigma = self.config.smoothing / step
        smooth = ndimage.gaussian_filter1d(dense, sigma, axis=0, mode="nearest")
        tight = self.clearance_at(smooth) < min(self.config.min_clearance, self.clearance_at(dense).min())
        if tight.any():
            weight = ndimage.gaussian_filter1d(tight.astype(float), sigma / 2, mode="nearest")
            weight = np.clip(weight * 4, 0, 1)[:, None]
            smooth = smooth * (1 - weight) + dense * weight
        smooth[0], smooth[-1] = dense[0], dense[-1]
        return resample(smooth, step)


def resample(polyline: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` m along a polyline (first and last kept)."""
    polyline = np.asarray(polyline, dtype=float)
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    polyline = polyline[keep]
    if len(polyline) < 2:
        return polyline
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    count = max(int(np.ceil(s[-1] / step)), 1) + 1
    t = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(t, s, polyline[:, 0]), np.interp(t, s, polyline[:, 1])])
