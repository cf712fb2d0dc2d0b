"""The master's routing state: live density map, cost-to-go field on a fixed tick, routes per position.

Routes are read off the latest field. Per request that is cheap: the walk from the client's cell is
followed (a few microseconds), the ETA is the sum of per-tick move times along it, and the line-of-sight
waypoints of the client's previous route are reused when the client is still on that route and the
field still sends it the same way (one sight-line check instead of simplifying the whole walk).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from density import DensityMap, people_per_m2
from density.sightline import line_is_clear
from floorplan.model import Floorplan
from routing.eta import WalkingModel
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
        walk: (L,) graph nodes from the start cell to the exit.
        corners: indices into ``walk`` of the waypoints (first 0, last L - 1); legs have line of sight.
        waypoints: world (x, y) of the corners, rounded to mm, as the API sends them.
        eta_s: estimated walking time (Weidmann's speed-density model, :mod:`routing.eta`).
    """

    exit_index: int
    exit_name: str
    walk: np.ndarray
    corners: np.ndarray
    waypoints: list[list[float]]
    eta_s: float


def step_times(graph: GridGraph, field: CostField, crowd: np.ndarray, *,
               model: WalkingModel = WalkingModel()) -> np.ndarray:
    """Seconds of every node's move to its next node on the field (0 at exits and where unreachable).

    A move costs ``length / speed(crowd density of the cell entered)``, as in :func:`routing.eta.walk_eta_s`,
    so a route's ETA is the sum over its walk.
    """
    moving = np.flatnonzero(field.next_node >= 0)
    ahead = field.next_node[moving]
    offsets = graph.cell_rc[ahead] - graph.cell_rc[moving]
    times = np.zeros(graph.nodes)
    times[moving] = graph.plan.resolution * np.hypot(offsets[:, 0], offsets[:, 1]) / model.speed(crowd[ahead])
    return times


class Navigator:
    """Density map, cost-to-go field and routes of one floorplan.

    Positions are reported as they arrive; :meth:`tick` (called at the server's tick rate)
    recomputes density, field and move times off the event loop and swaps them in.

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
        self.move_s = step_times(self.graph, self.field, np.zeros(self.graph.nodes))
        self.density_version = 0
        self.ticks = 0
        self.field_seconds = 0.0
        self.computed_at = time.monotonic()
        self.snap_cells = snap_m / plan.resolution
        self._snap_distance, self._nearest = ndimage.distance_transform_edt(~plan.free, return_indices=True)

    def report(self, client_id: str, xy: np.ndarray) -> None:
        """A client's current floor position (world metres)."""
        self.density.report(client_id, xy, time.monotonic())

    def remove(self, client_id: str) -> None:
        """A client left: it no longer adds to the density."""
        self.density.remove(client_id)

    async def tick(self) -> None:
        """Recompute density, field and move times in a thread, then swap them in."""
        version = self.density.version
        start = time.perf_counter()
        self.grid, self.field, self.move_s = await asyncio.to_thread(self._compute, time.monotonic())
        self.density_version = version
        self.field_seconds = time.perf_counter() - start
        self.computed_at = time.monotonic()
        self.ticks += 1

    def _compute(self, now: float) -> tuple[np.ndarray, CostField, np.ndarray]:
        """Density grid at ``now``, its field and move times (runs in a worker thread)."""
        grid = self.density.grid(now)
        field = compute_field(self.graph, grid, beta=self.beta)
        crowd = people_per_m2(grid[self.graph.cell_rc[:, 0], self.graph.cell_rc[:, 1]], gamma=self.gamma)
        return grid, field, step_times(self.graph, field, crowd)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a world point, as :meth:`Floorplan.world_to_cell` but for one point in plain Python."""
        (x0, y0), resolution = self.plan.origin, self.plan.resolution
        return self.plan.shape[0] - 1 - math.floor((y - y0) / resolution), math.floor((x - x0) / resolution)

    def node_at(self, xy: np.ndarray) -> int:
        """Graph node under a position, snapping from walls within ``snap_m``; OutOfMap otherwise."""
        row, col = self.cell_of(float(xy[0]), float(xy[1]))
        if not (0 <= row < self.plan.shape[0] and 0 <= col < self.plan.shape[1]):
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is outside the floorplan")
        if self._snap_distance[row, col] > self.snap_cells:
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall, "
                           f"{self._snap_distance[row, col] * self.plan.resolution:.1f} m from walkable floor")
        node = int(self.graph.node_of_cell[self._nearest[0][row, col], self._nearest[1][row, col]])
        if self.field.exit_index[node] < 0:
            raise OutOfMap(f"no exit can be reached from ({xy[0]:.2f}, {xy[1]:.2f})")
        return node

    def route(self, xy: np.ndarray, *, previous: RoutePlan | None = None) -> RoutePlan:
        """The optimal route from a position in the latest field (reusing ``previous`` where still valid)."""
        node = self.node_at(xy)
        walk, length = self.field.follow(np.array([node]))
        walk = walk[0, : length[0]]
        if previous is not None:
            plan = self._continued(previous, walk)
            if plan is not None:
                return plan
        kept = self.graph.node_of_cell[tuple(simplify_cells(self.plan.free, self.graph.cell_rc[walk]).T)]
        return self._plan(walk, np.flatnonzero(np.isin(walk, kept)))

    def _continued(self, previous: RoutePlan, walk: np.ndarray) -> RoutePlan | None:
        """``previous`` from the client's current node on, if the field still sends it the same way."""
        found = np.flatnonzero(previous.walk == walk[0])
        if not found.size or len(previous.walk) - found[0] != len(walk):
            return None
        position = int(found[0])
        if not (previous.walk[position:] == walk).all():
            return None
        ahead = int(np.searchsorted(previous.corners, position, side="right"))
        later = previous.corners[ahead:] - position
        if later.size:
            (r0, c0), (r1, c1) = self.graph.cell_rc[walk[0]], self.graph.cell_rc[walk[later[0]]]
            if not line_is_clear(self.plan.free, r0, c0, r1, c1):
                return None
        row, col = self.graph.cell_rc[walk[0]]
        start = self.plan.cell_to_world(row, col)
        return RoutePlan(exit_index=previous.exit_index, exit_name=previous.exit_name, walk=walk,
                         corners=np.concatenate(([0], later)),
                         waypoints=[[round(float(start[0]), 3), round(float(start[1]), 3)], *previous.waypoints[ahead:]],
                         eta_s=float(self.move_s[walk].sum()))

    def _plan(self, walk: np.ndarray, corners: np.ndarray) -> RoutePlan:
        """A RoutePlan of a walk with its waypoint indices."""
        exit_index = int(self.field.exit_index[walk[0]])
        return RoutePlan(exit_index=exit_index, exit_name=self.plan.exits[exit_index].name, walk=walk,
                         corners=corners, waypoints=np.round(self.graph.node_xy(walk[corners]), 3).tolist(),
                         eta_s=float(self.move_s[walk].sum()))

    def route_json(self, xy: np.ndarray, *, heading_deg: float | None,
                   previous: RoutePlan | None = None) -> tuple[dict, RoutePlan]:
        """The reply's ``route`` object for a position, and the plan behind it."""
        plan = self.route(xy, previous=previous)
        waypoints = [[round(float(xy[0]), 3), round(float(xy[1]), 3)], *plan.waypoints[1:]]
        return {
            "exit": plan.exit_name,
            "waypoints": waypoints,
            "eta_s": round(plan.eta_s, 2),
            "instructions": route_instructions(waypoints, heading_deg=heading_deg, exit_name=plan.exit_name),
        }, plan
