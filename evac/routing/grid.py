"""The floorplan as a graph: free cells are nodes, 8-connected moves are edges.

A diagonal move is allowed only when both orthogonal cells beside it are free,
so a path never cuts a wall corner. The step cost is the paper's,
``c(p, s) = beta * dist(p, s) + (1 - beta) * density[s]``, with ``dist`` in
metres and the density term counted per metre of cell (``* resolution``), so
that on the paper's 1 m grid it is exactly the paper's cost and on finer grids
the cost per metre walked stays the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from evac.floorplan.model import Floorplan

MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)])
MIN_STEP_COST = 1e-9
"""Keeps every edge weight positive (scipy drops zero-weight edges)."""
BETA = 0.5
"""Default weight ``beta`` of distance against density in the paper's step cost
``c(p, s) = beta * dist(p, s) + (1 - beta) * rho(s)`` (*Congestion-aware Evacuation Routing using
Augmented Reality Devices*, ICRA 2020; 1: distance only, 0: density only). Every routing signature
defaults to it; ``evac route --beta`` and ``evac serve --beta`` change it."""


@dataclass(frozen=True)
class Csr:
    """Edges grouped by one endpoint (compressed sparse rows), for the compiled searches.

    Attributes:
        ptr: (n + 1,) edges of node ``u`` are ``ptr[u]:ptr[u + 1]``.
        other: (m,) the edge's other endpoint.
        length_m: (m,) edge length in metres.
    """

    ptr: np.ndarray
    other: np.ndarray
    length_m: np.ndarray


def _csr(by: np.ndarray, other: np.ndarray, length_m: np.ndarray, nodes: int) -> Csr:
    """Group edges by node ``by``."""
    order = np.argsort(by, kind="stable")
    ptr = np.zeros(nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(by, minlength=nodes), out=ptr[1:])
    return Csr(ptr=ptr, other=np.ascontiguousarray(other[order], dtype=np.int64),
               length_m=np.ascontiguousarray(length_m[order], dtype=np.float64))


@dataclass(frozen=True)
class GridGraph:
    """Free cells of a floorplan as graph nodes with their 8-connected moves.

    Attributes:
        plan: the floorplan.
        node_of_cell: (rows, cols) int, node index of each free cell, -1 for walls.
        cell_rc: (n, 2) int, (row, col) of each node.
        src, dst: (m,) int, edge endpoints (a move from ``src`` into ``dst``).
        length_m: (m,) float, edge length in metres.
        exit_of_node: (n,) int, index of the exit a node belongs to, or -1.
        forward: out-edges of each node (``other`` = the node entered).
        backward: in-edges of each node (``other`` = the node left).
    """

    plan: Floorplan
    node_of_cell: np.ndarray
    cell_rc: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    length_m: np.ndarray
    exit_of_node: np.ndarray
    forward: Csr
    backward: Csr

    @property
    def nodes(self) -> int:
        """Number of nodes (free cells)."""
        return len(self.cell_rc)

    def exit_nodes(self, exit_index: int | None = None) -> np.ndarray:
        """Node indices of one exit, or of all exits."""
        if exit_index is None:
            return np.flatnonzero(self.exit_of_node >= 0)
        return np.flatnonzero(self.exit_of_node == exit_index)

    def node_costs(self, density: np.ndarray | None, beta: float) -> np.ndarray:
        """Density part of the step cost of entering each node, ``(1 - beta) * resolution * density``.

        ``density`` is a (rows, cols) grid, an (n,) array per node, or None (no density).
        """
        if density is None:
            return np.zeros(self.nodes)
        density = np.asarray(density, dtype=float)
        if density.shape != (self.nodes,):
            density = density[self.cell_rc[:, 0], self.cell_rc[:, 1]]
        return (1.0 - beta) * self.plan.resolution * density

    def step_costs(self, density: np.ndarray | None, beta: float) -> np.ndarray:
        """Cost of every edge for a density grid or per-node array (None = no density)."""
        cost = beta * self.length_m + self.node_costs(density, beta)[self.dst]
        return np.maximum(cost, MIN_STEP_COST)

    def adjacency(self, costs: np.ndarray, *, reverse: bool = False) -> sparse.csr_matrix:
        """Sparse (n, n) matrix of edge costs; ``reverse`` swaps each edge's direction."""
        rows, cols = (self.dst, self.src) if reverse else (self.src, self.dst)
        return sparse.csr_matrix((costs, (rows, cols)), shape=(self.nodes, self.nodes))

    def node_at(self, xy: np.ndarray) -> np.ndarray:
        """Node index of the cell under each world point (..., 2); -1 in walls or off the map."""
        row, col = self.plan.world_to_cell(xy)
        inside = self.plan.in_bounds(row, col)
        out = np.full(inside.shape, -1, dtype=int)
        out[inside] = self.node_of_cell[row[inside], col[inside]]
        return out

    def node_xy(self, nodes: np.ndarray) -> np.ndarray:
        """World (x, y) of node cell centres, shape (..., 2)."""
        rc = self.cell_rc[np.asarray(nodes)]
        return self.plan.cell_to_world(rc[..., 0], rc[..., 1])


def build_graph(plan: Floorplan, *, passable: np.ndarray | None = None) -> GridGraph:
    """The 8-connected, corner-safe graph of a floorplan's free cells.

    Arguments:
        plan: the floorplan.
        passable: optional (8, rows, cols) bool, ``passable[k, r, c]`` = the move ``MOVES[k]`` from
            cell (r, c) is allowed (e.g. by a finer grid, :mod:`routing.resolution`); on top of the rules above.
    """
    free = plan.free
    rows, cols = free.shape
    node_of_cell = np.full(free.shape, -1, dtype=int)
    cell_rc = np.argwhere(free)
    node_of_cell[cell_rc[:, 0], cell_rc[:, 1]] = np.arange(len(cell_rc))
    padded = np.pad(free, 1, constant_values=False)
    src, dst, length = [], [], []
    for k, (dr, dc) in enumerate(MOVES):
        target = padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
        ok = free & target
        if dr and dc:  # diagonal: both orthogonal neighbours must be free
            ok &= padded[1 + dr : 1 + dr + rows, 1 : 1 + cols] & padded[1 : 1 + rows, 1 + dc : 1 + dc + cols]
        if passable is not None:
            ok &= passable[k]
        r, c = np.nonzero(ok)
        src.append(node_of_cell[r, c])
        dst.append(node_of_cell[r + dr, c + dc])
        length.append(np.full(len(r), np.hypot(dr, dc) * plan.resolution))
    exit_mask = plan.exit_mask()
    src, dst, length_m = np.concatenate(src), np.concatenate(dst), np.concatenate(length)
    return GridGraph(
        plan=plan,
        node_of_cell=node_of_cell,
        cell_rc=cell_rc,
        src=src,
        dst=dst,
        length_m=length_m,
        exit_of_node=exit_mask[cell_rc[:, 0], cell_rc[:, 1]],
        forward=_csr(src, dst, length_m, len(cell_rc)),
        backward=_csr(dst, src, length_m, len(cell_rc)),
    )
