"""The master's routing state: live density map, cost-to-go field on a fixed tick, routes per position.

Routes are read off the latest field's :class:`server.routetable.RouteTable` (first corners memoized
per field version and shared by all clients, ETAs one table), so a request costs table look-ups.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
from scipy import ndimage

from evac.core.geometry import cell_of
from evac.density import GAMMA, DensityMap, people_per_m2
from evac.floorplan.model import Floorplan
from evac.routing.field import CostField, compute_field
from evac.routing.grid import BETA, GridGraph
from evac.routing.resolution import people_grid
from evac.server.errors import OutOfMap
from evac.server.instructions import route_instructions
from evac.server.routetable import RoutePlan, RouteTable, step_times


class Navigator:
    """Density map, cost-to-go field and routes of one floorplan.

    Positions are reported as they arrive; :meth:`tick` (called at the server's tick rate)
    recomputes density, field and its route table (move times, ETAs, corners warmed at the clients' positions)
    off the event loop and swaps them in. Density and field run on the floorplan's people-sized grid
    (:mod:`routing.resolution`); positions, snapping and the routes' lines of sight on the fine grid.

    Arguments:
        plan: the floorplan.
        beta: distance-versus-density weight.
        gamma: density gain.
        max_age_s: a position report fades out and expires after this long.
        snap_m: positions in a wall within this distance of walkable floor are moved onto it.
    """

    def __init__(self, plan: Floorplan, *, beta: float = BETA, gamma: float = GAMMA, max_age_s: float = 10.0,
                 snap_m: float = 1.0) -> None:
        self.plan = plan
        self.beta, self.gamma = beta, gamma
        self.people = people_grid(plan)
        self.graph: GridGraph = self.people.graph
        self.density = DensityMap(self.people.plan, gamma=gamma, max_age_s=max_age_s)
        self.grid = np.zeros(self.people.plan.shape)
        fine_rc = self.people.fine_rc
        self.people.waypoints(self.graph.exit_nodes()[:1])  # load the fine refinement's compiled code now
        self.node_world: list[list[float]] = np.round(plan.cell_to_world(fine_rc[:, 0], fine_rc[:, 1]), 3).tolist()
        self.routes = self._route_table(compute_field(self.graph, None, beta=beta), np.zeros(self.graph.nodes))
        self.density_version = 0
        self.ticks = 0
        self.field_seconds = 0.0
        self.computed_at = time.monotonic()
        self.snap_cells = snap_m / plan.resolution
        self._snap_distance, nearest = ndimage.distance_transform_edt(~plan.free, return_indices=True)
        self._snapped_node = np.where(self._snap_distance <= self.snap_cells,
                                      self.people.node_of_fine(nearest[0], nearest[1]), -1)

    def report(self, client_id: str, xy: np.ndarray) -> None:
        """A client's current floor position (world metres)."""
        self.density.report(client_id, xy, time.monotonic())

    def remove(self, client_id: str) -> None:
        """A client left: it no longer adds to the density."""
        self.density.remove(client_id)

    @property
    def field(self) -> CostField:
        """The latest cost-to-go field."""
        return self.routes.field

    async def tick(self) -> None:
        """Recompute density, field and route table in a thread, then swap them in."""
        version = self.density.version
        start = time.perf_counter()
        self.grid, self.routes = await asyncio.to_thread(self._compute, time.monotonic())
        self.density_version = version
        self.field_seconds = time.perf_counter() - start
        self.computed_at = time.monotonic()
        self.ticks += 1

    def _compute(self, now: float) -> tuple[np.ndarray, RouteTable]:
        """Density grid at ``now`` and the route table of its field, warmed at the clients' last positions
        (runs in a worker thread)."""
        grid = self.density.grid(now)
        crowd = people_per_m2(grid[self.graph.cell_rc[:, 0], self.graph.cell_rc[:, 1]], gamma=self.gamma)
        routes = self._route_table(compute_field(self.graph, grid, beta=self.beta), crowd, previous=self.routes)
        nodes = self.nodes_at(self.density.weights(now)[1])
        routes.warm(nodes[routes.field.exit_index[nodes] >= 0])
        return grid, routes

    def nodes_at(self, xy: np.ndarray) -> np.ndarray:
        """Graph nodes under (N, 2) positions after snapping, leaving out those off the map or in walls."""
        rows, cols = self.plan.world_to_cell(np.asarray(xy, dtype=float).reshape(-1, 2))
        inside = self.plan.in_bounds(rows, cols)
        nodes = self._snapped_node[rows[inside], cols[inside]]
        return nodes[nodes >= 0]

    def _route_table(self, field: CostField, crowd: np.ndarray, *, previous: RouteTable | None = None) -> RouteTable:
        """The routes of a field under per-node crowd densities (people/m^2), keeping what still holds of
        ``previous``."""
        return RouteTable(field, step_times(self.graph, field, crowd), free=self.plan.free,
                          cell_rc=self.people.fine_rc, node_world=self.node_world,
                          refine=self.people.waypoints if self.people.factor > 1 else None,
                          exit_names=self.plan.exit_names(), previous=previous)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a world point, as :meth:`Floorplan.world_to_cell` but for one point in plain Python."""
        (x0, y0), resolution = self.plan.origin, self.plan.resolution
        return cell_of(x, y, x0, y0, resolution, self.plan.shape[0])

    def node_at(self, xy: np.ndarray) -> int:
        """Graph node under a position, snapping from walls within ``snap_m``; OutOfMap otherwise."""
        row, col = self.cell_of(float(xy[0]), float(xy[1]))
        if not (0 <= row < self.plan.shape[0] and 0 <= col < self.plan.shape[1]):
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is outside the floorplan")
        node = int(self._snapped_node[row, col])
        if node < 0:
            raise OutOfMap(f"position ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall, "
                           f"{self._snap_distance[row, col] * self.plan.resolution:.1f} m from walkable floor")
        if self.field.exit_index[node] < 0:
            raise OutOfMap(f"no exit can be reached from ({xy[0]:.2f}, {xy[1]:.2f})")
        return node

    def route(self, xy: np.ndarray) -> RoutePlan:
        """The optimal route from a position in the latest field."""
        return self.routes.plan(self.node_at(xy))

    def route_json(self, xy: np.ndarray, *, heading_deg: float | None) -> tuple[dict, RoutePlan]:
        """The reply's ``route`` object for a position, and the plan behind it."""
        plan = self.route(xy)
        waypoints = [[round(float(xy[0]), 3), round(float(xy[1]), 3)], *plan.waypoints[1:]]
        return {
            "exit": plan.exit_name,
            "waypoints": waypoints,
            "eta_s": round(plan.eta_s, 2),
            "instructions": route_instructions(waypoints, heading_deg=heading_deg, exit_name=plan.exit_name),
        }, plan
