"""The master's routing state: the advice policy's assignment of every client, the live hazards, the
density map and one route table per exit.

Every client is assigned an exit by the advice policy (:mod:`evac.routing.policy`, ``evac serve
--policy``), re-planned off the event loop on its own cadence (:meth:`Navigator.replan`); a client
seen for the first time gets the cheapest exit on the policy's fields until the next re-plan. A
reply is the route of the client's own exit, read off that exit's :class:`server.routetable.RouteTable`
(first corners memoized per field version and shared by all clients heading there, ETAs one table),
so a request costs table look-ups; a client given gates by route-level advice (``reserve-paths``) is
routed through their borders first (:class:`evac.routing.paths.GateFields`), then on by the table. The tick (:meth:`Navigator.tick`) refreshes the density map and
the tables' ETAs. A client whose position lies in an open exit has left the building by it
(:meth:`Navigator.exits_reached`, the simulators' rule): it leaves the density map and the plan, so the policy
sees departures when they happen, not when the client falls silent. Density, fields and policy run on the floorplan's people-sized grid
(:mod:`routing.resolution`); positions, snapping and the routes' lines of sight on the fine grid.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from evac.core.geometry import cell_of
from evac.density import GAMMA, DensityMap, people_per_m2
from evac.density.sightline import clearance
from evac.floorplan.model import Floorplan
from evac.routing.field import ExitFields
from evac.routing.grid import BETA, GridGraph
from evac.routing.hazards import Closure, HazardBook
from evac.routing.gait import MAX_WALK_SPEED_MPS
from evac.routing.network import build_network
from evac.routing.paths import GateFields, Path, ahead
from evac.routing.policy import LiveState, Reserve, make_policy
from evac.routing.resolution import people_grid
from evac.server.errors import OutOfMap
from evac.server.instructions import route_instructions
from evac.server.routetable import RoutePlan, RouteTable, step_times


@dataclass(frozen=True)
class Replan:
    """The outcome of one re-plan, computed in a worker thread.

    Attributes:
        ids: the clients planned.
        exits: (N,) their exits.
        fields: the policy's per-exit fields.
        tables: one route table per exit for those fields.
        seconds: computing time.
        paths, gates: per client, the path and the gates of route-level advice (None: exits only).
    """

    ids: list[str]
    exits: np.ndarray
    fields: ExitFields
    tables: list[RouteTable]
    seconds: float
    paths: list[Path] | None = None
    gates: list[Path] | None = None


class Navigator:
    """Assignments, hazards, density map and route tables of one floorplan.

    Arguments:
        plan: the floorplan.
        policy: the advice policy's name (:class:`evac.routing.policy.PolicyName`).
        beta: distance-versus-density weight (the ``paper`` policies).
        gamma: density gain.
        max_age_s: a position report fades out and expires after this long.
        snap_m: positions in a wall within this distance of walkable floor are moved onto it.
    """

    def __init__(self, plan: Floorplan, *, policy: str = "best", beta: float = BETA, gamma: float = GAMMA,
                 max_age_s: float = 10.0, snap_m: float = 1.0) -> None:
        self.plan = plan
        self.beta, self.gamma = beta, gamma
        self.people = people_grid(plan)
        self.graph: GridGraph = self.people.graph
        network = build_network(plan) if self.people.factor > 1 else None  # regions of the walls as drawn
        self.policy = make_policy(policy, self.graph, network=network, beta=beta, gamma=gamma)
        self.hazards = HazardBook(self.graph)
        self.density = DensityMap(self.people.plan, gamma=gamma, max_age_s=max_age_s)
        self.grid = np.zeros(self.people.plan.shape)
        self.clear = clearance(plan.free)
        fine_rc = self.people.fine_rc
        self.people.waypoints(self.graph.exit_nodes()[:1])  # load the fine refinement's compiled code now
        self.node_world: list[list[float]] = np.round(plan.cell_to_world(fine_rc[:, 0], fine_rc[:, 1]), 3).tolist()
        self.fields = self.policy.distance(None)
        self.tables = self._tables(self.fields, np.zeros(self.graph.nodes), previous=None)
        self.assigned: dict[str, int] = {}
        self.planned: set[str] = set()
        self.paths: dict[str, Path] = {}
        self.gates: dict[str, Path] = {}
        by_path = isinstance(self.policy, Reserve) and self.policy.by_path
        self.gate_fields = GateFields(self.graph, self.policy.network) if by_path else None
        self.density_version = 0
        self.ticks = 0
        self.replans = 0
        self.newcomer_plans = 0
        self.field_seconds = 0.0
        self.replan_seconds = 0.0
        self.started = time.monotonic()
        self.computed_at = time.monotonic()
        self.exit_of_cell = plan.exit_mask()
        self.closed_exits = np.zeros(len(plan.exits), dtype=bool)
        self.snap_cells = snap_m / plan.resolution
        self._snap_distance, nearest = ndimage.distance_transform_edt(~plan.free, return_indices=True)
        self._snapped_node = np.where(self._snap_distance <= self.snap_cells,
                                      self.people.node_of_fine(nearest[0], nearest[1]), -1)

    def report(self, client_id: str, xy: np.ndarray) -> None:
        """A client's current floor position (world metres)."""
        self.density.report(client_id, xy, time.monotonic())

    def remove(self, client_id: str) -> None:
        """A client left: it no longer adds to the density and has no exit."""
        self.density.remove(client_id)
        self.assigned.pop(client_id, None)
        self.planned.discard(client_id)
        self.paths.pop(client_id, None)
        self.gates.pop(client_id, None)

    def exits_reached(self, xy: np.ndarray) -> np.ndarray:
        """(N,) the open exit each of (N, 2) world positions stands in (that person is out), -1 inside."""
        rows, cols = self.plan.world_to_cell(np.asarray(xy, dtype=float).reshape(-1, 2))
        inside = self.plan.in_bounds(rows, cols)
        reached = np.full(len(rows), -1)
        reached[inside] = self.exit_of_cell[rows[inside], cols[inside]]
        reached[(reached >= 0) & self.closed_exits[np.maximum(reached, 0)]] = -1
        return reached

    async def tick(self) -> None:
        """Recompute the density grid and the route tables' ETAs in a thread, then swap them in."""
        version, fields = self.density.version, self.fields
        start = time.perf_counter()
        self.grid, tables = await asyncio.to_thread(self._refresh, time.monotonic(), fields, self.tables)
        if self.fields is fields:  # a re-plan that swapped in new fields meanwhile keeps its own tables
            self.tables = tables
        self.density_version = version
        self.field_seconds = time.perf_counter() - start
        self.computed_at = time.monotonic()
        self.ticks += 1

    def _refresh(self, now: float, fields: ExitFields, tables: list[RouteTable]) -> tuple[np.ndarray, list[RouteTable]]:
        """Density grid at ``now`` and the tables of ``fields`` with its ETAs (runs in a worker thread)."""
        grid = self.density.grid(now)
        return grid, self._tables(fields, self._crowd(grid), previous=tables)

    def _crowd(self, grid: np.ndarray) -> np.ndarray:
        """Per-node people/m^2 of a density grid."""
        return people_per_m2(grid[self.graph.cell_rc[:, 0], self.graph.cell_rc[:, 1]], gamma=self.gamma)

    def _tables(self, fields: ExitFields, crowd: np.ndarray, *, previous: list[RouteTable] | None) -> list[RouteTable]:
        """One route table per exit of ``fields`` under per-node crowd densities (people/m^2), keeping what
        still holds of ``previous``."""
        tables = []
        for exit_index in range(fields.exits):
            field = fields.field(exit_index)
            tables.append(RouteTable(field, step_times(self.graph, field, crowd), free=self.plan.free, clear=self.clear,
                                     cell_rc=self.people.fine_rc, node_world=self.node_world,
                                     refine=self.people.waypoints if self.people.factor > 1 else None,
                                     exit_names=self.plan.exit_names(),
                                     previous=None if previous is None else previous[exit_index]))
        return tables

    async def replan(self, positions: dict[str, np.ndarray]) -> Replan:
        """Re-plan the clients at ``positions`` (id -> world xy) with the hazards in force, in a thread,
        and swap the new assignment in (clients that left meanwhile are dropped)."""
        result = await self._plan(positions, measured=True)
        self.fields, self.tables = result.fields, result.tables
        self._take(result, positions, result.ids)
        self.replans += 1
        return result

    async def place_newcomers(self, positions: dict[str, np.ndarray]) -> int:
        """Plan the clients at ``positions`` as :meth:`replan` does, but give the plan's advice only to those
        no plan has placed yet (until then :meth:`route` sends them to the cheapest exit); everyone else
        keeps their route until the next re-plan. Returns how many were placed."""
        fresh = [client_id for client_id in positions if client_id not in self.planned]
        if not fresh or (self._nodes_or_none(np.array([positions[i] for i in fresh]).reshape(-1, 2)) < 0).all():
            return 0
        result = await self._plan(positions, measured=False)
        newcomers = [client_id for client_id in result.ids if client_id not in self.planned]
        self._take(result, positions, newcomers)
        self.newcomer_plans += 1
        return len(newcomers)

    async def _plan(self, positions: dict[str, np.ndarray], *, measured: bool) -> Replan:
        """The policy's advice for the clients at ``positions`` on walkable floor (worker thread)."""
        ids = list(positions)
        nodes = self._nodes_or_none(np.array([positions[i] for i in ids]).reshape(-1, 2))
        keep = nodes >= 0
        ids = [i for i, k in zip(ids, keep) if k]
        current = np.array([self.assigned[i] if i in self.planned else -1 for i in ids], dtype=int)
        paths = [self.paths.get(i, ()) for i in ids] if self.gate_fields is not None else None
        closure = self.hazards.closure()
        self.closed_exits = closure.closed_exits
        result = await asyncio.to_thread(self._replan, ids, nodes[keep], current, closure, self.tables, paths,
                                         measured)
        self.replan_seconds = result.seconds
        return result

    def _take(self, result: Replan, positions: dict[str, np.ndarray], ids: list[str]) -> None:
        """Swap in the advice of ``result`` for the clients ``ids`` (those that left meanwhile are dropped)."""
        index = {client_id: k for k, client_id in enumerate(result.ids)}
        for client_id in ids:
            if client_id in self.assigned or client_id in positions:
                k = index[client_id]
                self.assigned[client_id] = int(result.exits[k])
                self.planned.add(client_id)
                if result.gates is not None:
                    self.paths[client_id], self.gates[client_id] = result.paths[k], result.gates[k]

    def _replan(self, ids: list[str], nodes: np.ndarray, current: np.ndarray, closure: Closure,
                tables: list[RouteTable], paths: list[Path] | None, measured: bool) -> Replan:
        """The policy's advice for clients at ``nodes`` (on ``paths``) and the route tables of its fields
        (worker thread)."""
        start = time.perf_counter()
        xy = self.graph.node_xy(nodes)
        if paths is not None:
            net = self.gate_fields.net
            paths = [ahead(net, p, r) for p, r in zip(paths, net.region_of(xy))]
        state = LiveState(xy=xy, current=current, closure=closure, time_s=time.monotonic() - self.started,
                          paths=paths, measured=measured)
        advice = self.policy.plan(state)
        if advice.fields is not self.fields:
            tables = self._tables(advice.fields, self._crowd(self.grid), previous=tables)
        for exit_index, table in enumerate(tables):
            table.warm(nodes[advice.exits == exit_index])
        return Replan(ids=ids, exits=advice.exits, fields=advice.fields, tables=tables,
                      seconds=time.perf_counter() - start, paths=advice.paths, gates=advice.gates)

    def _nodes_or_none(self, xy: np.ndarray) -> np.ndarray:
        """Graph nodes under (N, 2) positions after snapping; -1 off the map or in walls."""
        rows, cols = self.plan.world_to_cell(np.asarray(xy, dtype=float).reshape(-1, 2))
        inside = self.plan.in_bounds(rows, cols)
        nodes = np.full(len(rows), -1)
        nodes[inside] = self._snapped_node[rows[inside], cols[inside]]
        return nodes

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
        if not np.isfinite(self.fields.cost[:, node]).any():
            raise OutOfMap(f"no open exit can be reached from ({xy[0]:.2f}, {xy[1]:.2f})")
        return node

    def route(self, xy: np.ndarray, client_id: str | None = None) -> RoutePlan:
        """The route from a position: to the client's assigned exit (assigning the cheapest open exit to a
        client not planned yet), or for no client the cheapest exit."""
        node = self.node_at(xy)
        exit_index = self.assigned.get(client_id, -1) if client_id is not None else -1
        if exit_index < 0 or not np.isfinite(self.fields.cost[exit_index, node]):
            exit_index = int(np.argmin(self.fields.cost[:, node]))
            if client_id is not None:
                self.assigned[client_id] = exit_index
                self.gates.pop(client_id, None)
        gates = self.gates.get(client_id, ()) if client_id is not None else ()
        if gates:
            net = self.gate_fields.net
            gates = self.gates[client_id] = ahead(net, gates, int(net.region_of(np.asarray(xy, dtype=float)[None])[0]))
        return self._through_gates(node, xy, gates, exit_index) if gates else self.tables[exit_index].plan(node)

    def _through_gates(self, node: int, xy: np.ndarray, gates: Path, exit_index: int) -> RoutePlan:
        """The route from ``node`` through the borders of ``gates`` in turn, then on to the exit; its ETA
        counts the way to the last gate at free walking speed."""
        walk = [np.array([node])]
        for link in gates:
            walk.append(self.gate_fields.walk(link, int(walk[-1][-1]))[1:])
        nodes = np.concatenate(walk)
        tail = self.tables[exit_index].plan(int(nodes[-1]))
        head = np.round(self.people.waypoints(nodes, np.asarray(xy, dtype=float)), 3).tolist()
        metres = float(np.linalg.norm(np.diff(np.array(head), axis=0), axis=1).sum())
        return RoutePlan(node=node, exit_index=exit_index, exit_name=tail.exit_name,
                         waypoints=head + tail.waypoints[1:], eta_s=tail.eta_s + metres / MAX_WALK_SPEED_MPS,
                         gates=tuple(int(link) for link in gates))

    def route_json(self, xy: np.ndarray, *, heading_deg: float | None,
                   client_id: str | None = None) -> tuple[dict, RoutePlan]:
        """The reply's ``route`` object for a position (and client), and the plan behind it."""
        plan = self.route(xy, client_id)
        waypoints = [[round(float(xy[0]), 3), round(float(xy[1]), 3)], *plan.waypoints[1:]]
        return {
            "exit": plan.exit_name,
            "waypoints": waypoints,
            "eta_s": round(plan.eta_s, 2),
            "instructions": route_instructions(waypoints, heading_deg=heading_deg, exit_name=plan.exit_name),
            "gates": list(plan.gates),
        }, plan
