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

from dataclasses import dataclass
from enum import Enum

import numpy as np

from routing.field import compute_field
from routing.grid import GridGraph
from routing.search import plan_each


class Algorithm(str, Enum):
    """A routing algorithm."""

    FIELD = "field"
    MDASTAR = "mdastar"
    ASTAR = "astar"
    DIJKSTRA = "dijkstra"


@dataclass(frozen=True)
class Plans:
    """Optimal routes of many users, as node walks.

    Attributes:
        cost: (N,) optimal cost to the chosen exit (inf if no exit is reachable).
        exit_index: (N,) index of the exit reached (-1 if none).
        walk: (N, L) node indices from start to exit, padded with the last node.
        length: (N,) number of nodes of each walk (0 if unreachable).
    """

    cost: np.ndarray
    exit_index: np.ndarray
    walk: np.ndarray
    length: np.ndarray

    def nodes(self, i: int) -> np.ndarray:
        """The walk of user ``i`` (start to exit, unpadded)."""
        return self.walk[i, : self.length[i]]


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
             algorithm: Algorithm | str = Algorithm.FIELD, beta: float = 0.5) -> Plans:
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
            field = compute_field(self.graph, density, beta=beta)
            walk, length = field.follow(starts)
            reachable = np.isfinite(field.cost[starts])
            return Plans(cost=field.cost[starts], exit_index=field.exit_index[starts],
                         walk=walk, length=np.where(reachable, length, 0))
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


def pad_walks(flat: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Ragged walks ``flat[offsets[i]:offsets[i+1]]`` -> (N, L) padded with each walk's last node."""
    length = np.diff(offsets)
    width = max(int(length.max(initial=0)), 1)
    index = offsets[:-1, None] + np.minimum(np.arange(width), np.maximum(length - 1, 0)[:, None])
    walk = flat[np.minimum(index, max(len(flat) - 1, 0))] if len(flat) else np.full(index.shape, -1)
    return np.where(length[:, None] > 0, walk, -1)


def concat_plans(parts: list[Plans]) -> Plans:
    """Join the plans of consecutive groups of users (e.g. from several workers)."""
    if not parts:
        return Plans(cost=np.zeros(0), exit_index=np.zeros(0, dtype=int),
                     walk=np.zeros((0, 1), dtype=np.int64), length=np.zeros(0, dtype=int))
    width = max(p.walk.shape[1] for p in parts)
    walks = [np.pad(p.walk, ((0, 0), (0, width - p.walk.shape[1])), mode="edge") if p.walk.size
             else np.zeros((0, width), dtype=np.int64) for p in parts]
    return Plans(cost=np.concatenate([p.cost for p in parts]),
                 exit_index=np.concatenate([p.exit_index for p in parts]),
                 walk=np.concatenate(walks), length=np.concatenate([p.length for p in parts]))
