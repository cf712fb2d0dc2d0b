"""The four planners, all exactly optimal: Dijkstra, A* once per exit, multi-destination A*, field.

- ``dijkstra``: one search per user from their cell, stopped at the first exit cell closed.
- ``astar``: per user, one A* search per exit (heuristic: beta x octile distance in metres
  to that exit's nearest cell); the cheapest exit wins.
- ``mdastar``: the paper's multi-destination A* (Algorithm 1): one search per user with
  all exits as goals and the heuristic beta x octile distance to the NEAREST exit cell.
  Every step costs at least ``beta * length``, so the heuristic is admissible and
  consistent and the search is exactly optimal (unlike the authors' unscaled heuristic).
- ``field``: one reverse multi-source Dijkstra from all exits; all users' paths are read off it.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from evac.routing.field import compute_field
from evac.routing.grid import BETA, GridGraph
from evac.routing.plans import Plans, pad_walks, plans_from_field
from evac.routing.search import plan_each


class Algorithm(str, Enum):
    """A routing algorithm."""

    FIELD = "field"
    MDASTAR = "mdastar"
    ASTAR = "astar"
    DIJKSTRA = "dijkstra"


def octile_m(graph: GridGraph, goal_nodes: np.ndarray) -> np.ndarray:
    """Octile distance in metres from every node to the nearest of ``goal_nodes`` (inf if none)."""
    if len(goal_nodes) == 0:
        return np.full(graph.nodes, np.inf)
    best = np.full(graph.nodes, np.inf)
    for goal_rc in graph.cell_rc[goal_nodes]:
        d = np.abs(graph.cell_rc - goal_rc)
        steps = d.max(axis=1) + (np.sqrt(2.0) - 1.0) * d.min(axis=1)
        np.minimum(best, steps, out=best)
    return best * graph.plan.resolution


class Planner:
    """Plans routes on one grid graph with any of the four algorithms.

    The heuristic tables of the A* variants depend only on the floorplan and are
    computed once here.

    Arguments:
        graph: the floorplan's grid graph.
    """

    def __init__(self, graph: GridGraph):
        self.graph = graph
        exit_count = len(graph.plan.exits)
        self._exit_goals = np.stack([graph.exit_of_node == k for k in range(exit_count)])
        self._exit_octile = np.stack([octile_m(graph, graph.exit_nodes(k)) for k in range(exit_count)])
        self._any_goal = (graph.exit_of_node >= 0)[None]
        self._nearest_octile = self._exit_octile.min(axis=0)[None]

    def plan(self, starts: np.ndarray, density: np.ndarray | None = None, *,
             algorithm: Algorithm | str = Algorithm.FIELD, beta: float = BETA) -> Plans:
        """Optimal routes from ``starts`` (node indices, all valid) for one density map.

        Arguments:
            starts: (N,) start nodes.
            density: (rows, cols) grid or (n,) per node, or None (distance only).
            algorithm: which planner to use; all return the same optimal costs.
            beta: distance weight of the step cost.
        """
        algorithm = Algorithm(algorithm)
        starts = np.ascontiguousarray(starts, dtype=np.int64)
        if algorithm is Algorithm.FIELD:
            return plans_from_field(compute_field(self.graph, density, beta=beta), starts)
        goals, heuristic = self._search_tables(algorithm, beta)
        graph = self.graph
        cost, goal_node, flat, offsets = plan_each(
            graph.forward.ptr, graph.forward.other, graph.forward.length_m,
            graph.node_costs(density, beta), float(beta), starts, goals, heuristic,
        )
        return Plans(cost=cost, exit_index=np.where(goal_node >= 0, graph.exit_of_node[goal_node], -1),
                     walk=pad_walks(flat, offsets), length=np.diff(offsets))

    def _search_tables(self, algorithm: Algorithm, beta: float) -> tuple[np.ndarray, np.ndarray]:
        """Goal sets and heuristics (K, n) of a per-user algorithm."""
        if algorithm is Algorithm.DIJKSTRA:
            return self._any_goal, np.zeros_like(self._nearest_octile)
        if algorithm is Algorithm.MDASTAR:
            return self._any_goal, beta * self._nearest_octile
        return self._exit_goals, beta * self._exit_octile

