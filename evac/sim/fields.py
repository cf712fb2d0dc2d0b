"""Per-exit cost-to-go fields on the grid graph and the walking direction they give.

Unlike :func:`evac.routing.field.compute_field` (best exit for each cell), these keep
one field per exit so that a person can be sent to an exit that is not the
cheapest from where they stand; for the cheapest exit both agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.routing.field import exit_fields
from evac.routing.grid import GridGraph


LOOKAHEAD_M = 1.5
"""How far down its path a person aims (smooths the 8-connected grid path)."""


@dataclass(frozen=True)
class ExitFields:
    """Cost-to-go to each exit separately.

    Attributes:
        cost: (exits, nodes) cost from every node to each exit (inf if unreachable).
        target: (exits, nodes) node a person at each node aims at, ``LOOKAHEAD_M`` down the path.
    """

    cost: np.ndarray
    target: np.ndarray

    @property
    def exits(self) -> int:
        """Number of exits."""
        return self.cost.shape[0]

    def best_exit(self, nodes: np.ndarray) -> np.ndarray:
        """Index of the cheapest exit from each node."""
        return np.argmin(self.cost[:, nodes], axis=0)


def _wall_counter(graph: GridGraph):
    """A function counting wall cells in the bounding box of two cells (by summed-area table)."""
    table = np.pad((~graph.plan.free).astype(np.int32).cumsum(0).cumsum(1), ((1, 0), (1, 0)))

    def walls_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ra, ca, rb, cb = graph.cell_rc[a, 0], graph.cell_rc[a, 1], graph.cell_rc[b, 0], graph.cell_rc[b, 1]
        r0, r1 = np.minimum(ra, rb), np.maximum(ra, rb) + 1
        c0, c1 = np.minimum(ca, cb), np.maximum(ca, cb) + 1
        return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]

    return walls_between


def _lookahead(graph: GridGraph, step: np.ndarray, steps: int) -> np.ndarray:
    """The farthest node up to ``steps`` moves down the path whose bounding box with the start is
    wall-free (so the straight line there never crosses a wall); exits stay put."""
    walls_between = _wall_counter(graph)
    start = np.arange(len(step))
    target, ahead = start.copy(), start.copy()
    open_view = np.ones(len(step), dtype=bool)
    for _ in range(steps):
        ahead = step[ahead]
        open_view &= walls_between(start, ahead) == 0
        target = np.where(open_view, ahead, target)
    return target


def walking_fields(graph: GridGraph, density: np.ndarray | None = None, *, beta: float = 1.0) -> ExitFields:
    """Per-exit cost-to-go (:func:`evac.routing.field.exit_fields`) with each node's aim down its path.

    Arguments:
        graph: the floorplan's grid graph.
        density: (rows, cols) or per-node density, or None for walking distance only.
        beta: weight of distance against density in the step cost (1: distance only, cost in metres).
    """
    steps = max(1, int(round(LOOKAHEAD_M / graph.plan.resolution)))
    fields = exit_fields(graph, density, beta=beta)
    nodes = np.arange(graph.nodes)
    targets = [_lookahead(graph, np.where(f.next_node >= 0, f.next_node, nodes), steps) for f in fields]
    return ExitFields(cost=np.stack([f.cost for f in fields]), target=np.stack(targets))


def distance_fields(graph: GridGraph) -> ExitFields:
    """Walking distance (m) to every exit."""
    return walking_fields(graph)
