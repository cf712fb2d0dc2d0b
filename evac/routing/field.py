"""The cost-to-go field: one reverse multi-source Dijkstra from all exits serves every user.

After each density update the field gives, for every free cell, the optimal
cost to the best exit, which exit that is, and the next cell on the way; a
user's route is read off by following next cells, and all users' routes are
followed at once (compiled, :func:`routing.search.follow_all`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from evac.routing.grid import BETA, GridGraph
from evac.routing.search import follow_all, reverse_field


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
        return follow_all(self.next_node, np.ascontiguousarray(starts, dtype=np.int64))


def compute_field(graph: GridGraph, density: np.ndarray | None = None, *, beta: float = BETA,
                  exits: Sequence[int] | None = None) -> CostField:
    """One reverse multi-source Dijkstra from the exit cells.

    Arguments:
        graph: the floorplan's grid graph.
        density: (rows, cols) density map or (n,) per node, or None for distance only.
        beta: weight of distance against density in the step cost.
        exits: indices of the exits to route to (default: all).
    """
    if exits is None:
        sources = graph.exit_nodes()
    else:
        sources = np.flatnonzero(np.isin(graph.exit_of_node, np.asarray(exits, dtype=int)))
    cost, next_node, source = reverse_field(
        graph.backward.ptr, graph.backward.other, graph.backward.length_m,
        graph.node_costs(density, beta), float(beta), sources.astype(np.int64),
    )
    exit_index = np.where(source >= 0, graph.exit_of_node[np.maximum(source, 0)], -1)
    return CostField(graph=graph, cost=cost, next_node=next_node, exit_index=exit_index)


def exit_fields(graph: GridGraph, density: np.ndarray | None = None, *,
                beta: float = BETA) -> list[CostField]:
    """One field per exit, in exit order: the cost of every node to each exit (for hysteresis)."""
    return [compute_field(graph, density, beta=beta, exits=[k]) for k in range(len(graph.plan.exits))]
