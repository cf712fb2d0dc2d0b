"""The paper's density kernel, masked by line of sight so density never leaks through walls.

The paper's map is ``rho(x, y) = sum over the cells of a patch centred at (x, y)
of gamma * N / sqrt(2 pi) * exp(-d^2 / 2)``, ``N`` the people in a cell and ``d``
its distance to (x, y). Here ``d`` is in metres, so the map does not depend on the
grid's resolution; on the paper's 1 m grid, cells and metres coincide and the map
is exactly the paper's. The patch is a square of half-width ``radius_m``.

Beyond the paper, a cell only receives density from a cell it can see: the straight
segment between the two cell centres must stay in free space (with the graph's
no-corner-cutting rule), so a crowd in one room leaves the far side of a wall at
zero. The kernel is precomputed once per floorplan as a sparse matrix (source
node x target node); a density map scatters each occupied node's row (compiled),
so its cost grows with the cells people stand on, not with the floor's size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import sparse

from evac.density.sightline import sight_line_cells
from evac.floorplan.model import Floorplan

GAMMA = 5.0
"""Default density gain ``gamma`` of the paper's kernel ``gamma * N / sqrt(2 pi) * exp(-d^2 / 2)``
(*Congestion-aware Evacuation Routing using Augmented Reality Devices*, ICRA 2020: gamma = 5). It scales
the density term of the routing step cost (see :data:`evac.routing.grid.BETA`). Every density signature
defaults to it; ``evac route --gamma`` and ``evac serve --gamma`` change it."""


@dataclass(frozen=True)
class DensityKernel:
    """A floorplan's visibility-masked density kernel.

    Attributes:
        plan: the floorplan.
        gamma: the paper's density gain.
        radius_m: half-width of the square patch, metres.
        node_of_cell: (rows, cols) node index of each free cell, -1 in walls.
        free_flat: (n,) flat grid index of each node.
        matrix: (n, n) CSR, ``matrix[source, target]`` = kernel weight.
    """

    plan: Floorplan
    gamma: float
    radius_m: float
    node_of_cell: np.ndarray
    free_flat: np.ndarray
    matrix: sparse.csr_matrix

    @property
    def peak(self) -> float:
        """The density one person adds to their own cell: ``gamma / sqrt(2 pi)``."""
        return self.gamma / math.sqrt(2.0 * math.pi)

    def node_density(self, node_counts: np.ndarray) -> np.ndarray:
        """Density at every node for (fractional) people counts per node."""
        counts = np.ascontiguousarray(node_counts, dtype=np.float64)
        return _scatter(self.matrix.indptr, self.matrix.indices, self.matrix.data, counts)

    def to_grid(self, node_values: np.ndarray) -> np.ndarray:
        """A (rows, cols) float grid holding ``node_values`` on free cells and 0 in walls."""
        grid = np.zeros(self.plan.shape)
        grid.ravel()[self.free_flat] = node_values
        return grid


def build_kernel(plan: Floorplan, *, gamma: float = GAMMA, radius_m: float = 2.0) -> DensityKernel:
    """Precompute the visibility-masked kernel of a floorplan.

    Arguments:
        plan: the floorplan.
        gamma: the paper's gain (5 in the paper).
        radius_m: half-width of the square patch in metres (2 m = the paper's 5 x 5 cells at 1 m).
    """
    free = plan.free
    rows, cols = free.shape
    node_of_cell = np.full(free.shape, -1, dtype=np.int64)
    free_flat = np.flatnonzero(free)
    node_of_cell.ravel()[free_flat] = np.arange(len(free_flat))
    reach = max(int(math.floor(radius_m / plan.resolution + 1e-9)), 0)
    pad = reach + 1
    padded = np.pad(free, pad, constant_values=False)
    targets, sources, weights = [], [], []
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            visible = free.copy()
            for rr, cc in np.unique(sight_line_cells(dr, dc), axis=0):
                visible &= padded[pad + rr : pad + rr + rows, pad + cc : pad + cc + cols]
            r, c = np.nonzero(visible)
            sources.append(node_of_cell[r, c])
            targets.append(node_of_cell[r + dr, c + dc])
            distance_m = plan.resolution * math.hypot(dr, dc)
            weights.append(np.full(len(r), gamma / math.sqrt(2 * math.pi) * math.exp(-distance_m**2 / 2)))
    n = len(free_flat)
    matrix = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(sources), np.concatenate(targets))), shape=(n, n)
    )
    return DensityKernel(plan=plan, gamma=gamma, radius_m=radius_m, node_of_cell=node_of_cell,
                         free_flat=free_flat, matrix=matrix)


@numba.njit(cache=True, nogil=True)
def _scatter(ptr: np.ndarray, target: np.ndarray, weight: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``counts @ matrix`` for a CSR matrix, skipping the (many) nodes nobody stands on."""
    out = np.zeros(len(counts))
    for source in range(len(counts)):
        count = counts[source]
        if count != 0.0:
            for e in range(ptr[source], ptr[source + 1]):
                out[target[e]] += weight[e] * count
    return out
