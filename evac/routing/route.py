"""Route records for users: exit, cost, ETA and a simplified path in world metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.density import GAMMA, density_grid, people_per_m2
from evac.core.errors import EvacError
from evac.routing.eta import walk_eta_s
from evac.routing.gait import Weidmann
from evac.routing.grid import BETA, GridGraph
from evac.routing.planners import Planner
from evac.routing.plans import Plans
from evac.routing.resolution import PeopleGrid


class RoutingError(EvacError):
    """A position or request that cannot be routed."""


@dataclass(frozen=True)
class Route:
    """One user's route to an exit.

    Attributes:
        exit: name of the exit.
        cost: the paper's path cost (beta * metres + (1 - beta) * density per metre).
        eta_s: estimated walking time, seconds (see :mod:`routing.eta`).
        path: (K, 2) waypoints in world metres, start cell to exit cell, each leg a
            clear line of sight.
    """

    exit: str
    cost: float
    eta_s: float
    path: np.ndarray

    def to_json(self, agent: int) -> dict:
        """The route as ``{"agent", "exit", "cost", "eta_s", "path"}``."""
        return {"agent": agent, "exit": self.exit, "cost": round(float(self.cost), 6),
                "eta_s": round(float(self.eta_s), 3),
                "path": [[round(float(x), 4), round(float(y), 4)] for x, y in self.path]}


def start_nodes(graph: GridGraph, positions_xy: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
    """Start node of each position and, for positions that cannot be routed, why.

    Returns:
        ``(nodes, problems)``: node per position (-1 where it cannot start) and a
        message per position (None when fine).
    """
    xy = np.asarray(positions_xy, dtype=float).reshape(-1, 2)
    finite = np.isfinite(xy).all(axis=1)
    off_map = np.asarray(graph.plan.origin, dtype=float) - 1e6
    nodes = graph.node_at(np.where(finite[:, None], xy, off_map))
    row, col = graph.plan.world_to_cell(np.where(finite[:, None], xy, off_map))
    inside = graph.plan.in_bounds(row, col)
    problems: list[str | None] = []
    for (x, y), node, on_map in zip(xy, nodes, inside):
        if not np.isfinite([x, y]).all():
            problems.append("position is not a finite number")
        elif not on_map:
            problems.append(f"position ({x:g}, {y:g}) is outside the map")
        elif node < 0:
            problems.append(f"position ({x:g}, {y:g}) is inside a wall")
        else:
            problems.append(None)
    return np.where([p is None for p in problems], nodes, -1), problems


def route_of(graph: GridGraph, plans: Plans, i: int, *, people_per_m2: np.ndarray | None = None,
             model: Weidmann = Weidmann(), people: PeopleGrid | None = None,
             start_xy: np.ndarray | None = None) -> Route:
    """The :class:`Route` of user ``i`` of ``plans``.

    ``people``: the people-sized grid ``graph`` belongs to, whose fine grid the waypoints are refined on
    (default: ``graph`` is the floorplan's own grid); ``start_xy``: where the user stands (world metres).

    Raises:
        RoutingError: if no exit is reachable from the user's cell.
    """
    if plans.exit_index[i] < 0 or not np.isfinite(plans.cost[i]):
        raise RoutingError("no exit is reachable from this position")
    nodes = plans.nodes(i)
    eta = walk_eta_s(graph, nodes[None], np.array([len(nodes)]), people_per_m2, model=model)[0]
    people = PeopleGrid.of_graph(graph) if people is None else people
    return Route(exit=graph.plan.exits[plans.exit_index[i]].name, cost=float(plans.cost[i]),
                 eta_s=float(eta), path=people.waypoints(nodes, start_xy))


@dataclass(frozen=True)
class CrowdRoutes:
    """Routes of a whole crowd.

    Attributes:
        outcomes: per person, a :class:`Route` or the message why they cannot be routed.
        density: (rows, cols) density grid used (None without density).
    """

    outcomes: list[Route | str]
    density: np.ndarray | None

    def to_json(self) -> dict:
        """``{"routes": [...]}`` with ``{"agent": i, "error": msg}`` for unroutable people."""
        return {"routes": [o.to_json(i) if isinstance(o, Route) else {"agent": i, "error": o}
                           for i, o in enumerate(self.outcomes)]}

    @property
    def routes(self) -> list[Route]:
        """The routes found."""
        return [o for o in self.outcomes if isinstance(o, Route)]


def route_crowd(planner: Planner, positions_xy: np.ndarray, *, algorithm: str = "field",
                beta: float = BETA, gamma: float = GAMMA, use_density: bool = True,
                model: Weidmann = Weidmann(), people: PeopleGrid | None = None) -> CrowdRoutes:
    """Route everyone at ``positions_xy`` (N, 2), the density map built from the crowd itself.

    People in walls or off the map get an error message instead of a route and do
    not count in the density map. ``people``: the people-sized grid the planner's graph belongs to;
    walls are then checked and waypoints refined on its fine grid.
    """
    graph = planner.graph
    nodes, problems = start_nodes(graph, positions_xy)
    xy = np.asarray(positions_xy, dtype=float).reshape(-1, 2)
    if people is not None:
        placed = np.flatnonzero(nodes >= 0)
        for i in placed[~people.fine.is_free(xy[placed])]:
            nodes[i], problems[i] = -1, f"position ({xy[i, 0]:g}, {xy[i, 1]:g}) is inside a wall"
    ok = nodes >= 0
    grid = density_grid(graph.plan, xy[ok], gamma=gamma) if use_density else None
    plans = planner.plan(nodes[ok], grid, algorithm=algorithm, beta=beta)
    crowd = people_per_m2(grid[graph.cell_rc[:, 0], graph.cell_rc[:, 1]], gamma=gamma) if use_density else None
    outcomes: list[Route | str] = list(problems)  # type: ignore[arg-type]
    for k, i in enumerate(np.flatnonzero(ok)):
        try:
            outcomes[i] = route_of(graph, plans, k, people_per_m2=crowd, model=model, people=people,
                                   start_xy=xy[i] if people is not None else None)
        except RoutingError as err:
            outcomes[i] = str(err)
    return CrowdRoutes(outcomes=outcomes, density=grid)
