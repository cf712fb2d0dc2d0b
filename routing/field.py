"""The cost-to-go field: one reverse multi-source Dijkstra from all exits serves every user.

After each density update the field gives, for every free cell, the optimal
cost to the best exit, which exit that is, and the next cell on the way; a
user's route is read off by following next cells, and all users' routes are
followed at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csgraph

from routing.grid import GridGraph


@dataclass(frozen=True)
class CostField:
    """Optimal cost-to-go of every node, for one density map.

    Attributes:
        graph: the grid graph it was computed on.
        cost: (n,) float, optimal cost from each node to its best exit (inf if none).
        next_node: (n,) int, next node on the optimal path (-1 at exits and where unreachable).
        exit_index: (n,) int, index of the exit the optimal path leads to (-1 if unreachable).
    """

    graph: GridGraph
    cost: np.ndarray
    next_node: np.ndarray
    exit_index: np.ndarray

    def follow(self, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Follow the field from many start nodes at once.

        Returns:
            (walk, length): ``walk`` is (len(starts), L) node indices, each row the
            optimal path padded with its last node; ``length`` the nodes per path.
        """
        current = np.asarray(starts, dtype=int).copy()
        steps = [current]
        while True:
            ahead = self.next_node[current]
            moving = ahead >= 0
            if not moving.any():
                break
            current = np.where(moving, ahead, current)
            steps.append(current)
        walk = np.stack(steps, axis=1)
        length = 1 + np.count_nonzero(walk[:, 1:] != walk[:, :-1], axis=1)
        return walk, length


def compute_field(graph: GridGraph, density: np.ndarray | None = None, *, beta: float = 0.5) -> CostField:
    """One reverse multi-source Dijkstra from every exit cell.

    Arguments:
        graph: the floorplan's grid graph.
        density: (rows, cols) density map, or None for distance only.
        beta: weight of distance against density in the step cost.
    """
    reverse = graph.adjacency(graph.step_costs(density, beta), reverse=True)
    exits = graph.exit_nodes()
    cost, predecessor, source = csgraph.dijkstra(
        reverse, directed=True, indices=exits, min_only=True, return_predecessors=True
    )
    next_node = np.where(predecessor >= 0, predecessor, -1)
    exit_index = np.where(source >= 0, graph.exit_of_node[np.maximum(source, 0)], -1)
    return CostField(graph=graph, cost=cost, next_node=next_node, exit_index=exit_index)
