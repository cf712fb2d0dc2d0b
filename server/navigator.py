"""The master's routing state: live density map, cost-to-go field on a fixed tick, routes per position."""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from density import DensityMap, people_per_m2
from floorplan.model import Floorplan
from routing.eta import walk_eta_s
from routing.field import CostField, compute_field
from routing.grid import GridGraph, build_graph
from routing.simplify import simplify_cells
from server.errors import OutOfMap
from server.instructions import route_instructions


@dataclass(frozen=True)
class RoutePlan:
    """One route read off the field.

    Attributes:
        exit_index: index of the exit in the floorplan.
        exit_name: its name.
        waypoints: (n, 2) world metres from the start cell to the exit.
        waypoint_list: the same rounded to mm, as the API sends them.
        eta_s: estimated walking time (Weidmann's speed-density model, :mod:`routing.eta`).
        cost: optimal cost-to-go of the start cell.
    """

    exit_index: int
    exit_name: str
    waypoints: np.ndarray
    waypoint_list: list[list[float]]
    eta_s: float
    cost: float


class Navigator:
    """Density map, cost-to-go field and routes of one floorplan.

    Positions are reported as they arrive; :meth:`tick` (called at the server's tick rate)
    recomputes density and field off the event loop and swaps them in; routes are read from
    the latest field and cached per start cell until the next tick.

    Arguments:
        plan: the floorplan.
        beta: distance-versus-density weight.
        gamma: density gain.
        max_age_s: a position report fades out and expires after this long.
        snap_m: positions in a wall within this distance of walkable floor are moved onto it.
    """

    def __init__(self, plan: Floorplan, *, beta: float = 0.5, gamma: float = 5.0, max_age_s: float = 10.0,
                 snap_m: float = 1.0) -> None:
        self.plan = plan
        self.beta, self.gamma = beta, gamma
        self.graph: GridGraph = build_graph(plan)
        self.density = DensityMap(plan, gamma=gamma, max_age_s=max_age_s)
        self.grid = np.zeros(plan.shape)
        self.field: CostField = compute_field(self.graph, None, beta=beta)
        self.crowd = np.zeros(self.graph.nodes)
        self.density_version = 0
        self.ticks = 0
        self.field_seconds = 0.0
        self.computed_at = time.monotonic()
        self.snap_cells = snap_m / plan.resolution
        distance, nearest = ndimage.distance_transform_edt(~plan.free, return_indices=True)
        self._snap_distance = distance
        self._nearest = nearest
        self._routes: dict[int, RoutePlan] = {}

    def report(self, client_id: str, xy: np.ndarray) -> None:
        """A client's current floor position (world metres)."""
        self.density.report(client_id, xy, time.monotonic())

    def remove(self, client_id: str) -> None:
        """A client left: it no longer adds to the density."""
        self.density.remove(client_id)

    async def tick(self) -> None:
        """Recompute density and field in a thread, then swap them in."""
        version = self.density.version
        start = time.perf_counter()
        grid, field = await asyncio.to_thread(self._compute, time.monotonic())
        self.grid, self.field = grid, field
        self.crowd = people_per_m2(grid[self.graph.cell_rc[:, 0], self.graph.cell_rc[:, 1]], gamma=self.gamma)
        self.density_version = version
        self.field_seconds = time.perf_counter() - start
        self.computed_at = time.monotonic()
        self.ticks += 1
        self._routes = {}

    def _compute(self, now: float) -> tuple[np.ndarray, CostField]:
        """Density grid at ``now`` and its field (runs in a worker thread)."""
        grid = self.density.grid(now)
        return grid, compute_field(self.graph, grid, beta=self.beta)

    def node_at(self, xy: np.ndarray) -> int:
        """Graph node under a position, snapping from walls within ``snap_m``; OutOfMap otherwise."""
        row, col = self.cell_of(float(xy[0]), float(xy[1]))
        if not (0 <= row < self.plan.shape[0] and 0 <= col < self.plan.shape[1]):
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is outside the floorplan")
        if self._snap_distance[row, col] > self.snap_cells:
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall, "
                           f"{self._snap_distance[row, col] * self.plan.resolution:.1f} m from walkable floor")
        row, col = self._nearest[0][row, col], self._nearest[1][row, col]
        node = int(self.graph.node_of_cell[row, col])
        if self.field.exit_index[node] < 0:
            raise OutOfMap(f"no exit can be reached from ({xy[0]:.2f}, {xy[1]:.2f})")
        return node

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a world point, as :meth:`Floorplan.world_to_cell` but for one point in plain Python."""
        (x0, y0), resolution = self.plan.origin, self.plan.resolution
        return self.plan.shape[0] - 1 - math.floor((y - y0) / resolution), math.floor((x - x0) / resolution)

    def route_at(self, xy: np.ndarray) -> RoutePlan:
        """The optimal route from a position, read from the latest field."""
        node = self.node_at(xy)
        plan = self._routes.get(node)
        if plan is None:
            plan = self._routes[node] = self._route_from_node(node)
        return plan

    def _route_from_node(self, node: int) -> RoutePlan:
        """Follow the field from one node to its exit."""
        walk, length = self.field.follow(np.array([node]))
        cells = simplify_cells(self.plan.free, self.graph.cell_rc[walk[0, : length[0]]])
        exit_index = int(self.field.exit_index[node])
        waypoints = self.plan.cell_to_world(cells[:, 0], cells[:, 1])
        return RoutePlan(exit_index=exit_index, exit_name=self.plan.exits[exit_index].name,
                         waypoints=waypoints, waypoint_list=np.round(waypoints, 3).tolist(),
                         eta_s=float(walk_eta_s(self.graph, walk, length, self.crowd)[0]),
                         cost=float(self.field.cost[node]))

    def route_json(self, xy: np.ndarray, *, heading_deg: float | None) -> tuple[dict, int]:
        """The reply's ``route`` object for a position, and the exit index it leads to."""
        plan = self.route_at(xy)
        waypoints = [[round(float(xy[0]), 3), round(float(xy[1]), 3)], *plan.waypoint_list[1:]]
        return {
            "exit": plan.exit_name,
            "waypoints": waypoints,
            "eta_s": round(plan.eta_s, 2),
            "instructions": route_instructions(waypoints, heading_deg=heading_deg, exit_name=plan.exit_name),
        }, plan.exit_index
