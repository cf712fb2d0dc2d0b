"""Line of sight on a floorplan grid, shared by the density kernel and route simplification."""

from __future__ import annotations

import numba
import numpy as np

SIGHT_MARGIN = 0.125
"""Half-size (in cells) of the box swept along a sight line: every cell it touches must be free."""


@numba.njit(cache=True)
def sight_line_cells(dr: int, dc: int) -> np.ndarray:
    """Cell offsets (k, 2) that a sight line from cell (0, 0) to cell (dr, dc) passes, ends included.

    A small box is swept along the segment between the cell centres, so a line that
    grazes a wall corner counts as blocked, as a diagonal move past a corner does.
    Offsets may repeat.
    """
    samples = 8 * max(abs(dr), abs(dc)) + 1
    cells = np.empty((4 * samples, 2), dtype=np.int64)
    k = 0
    for s in range(samples):
        t = s / (samples - 1) if samples > 1 else 0.0
        for er in (-SIGHT_MARGIN, SIGHT_MARGIN):
            for ec in (-SIGHT_MARGIN, SIGHT_MARGIN):
                cells[k, 0] = int(np.floor(t * dr + er + 0.5))
                cells[k, 1] = int(np.floor(t * dc + ec + 0.5))
                k += 1
    return cells


@numba.njit(cache=True)
def line_is_clear(free: np.ndarray, r0: int, c0: int, r1: int, c1: int) -> bool:
    """True if the sight line between the centres of cells (r0, c0) and (r1, c1) stays in free cells."""
    rows, cols = free.shape
    dr, dc = r1 - r0, c1 - c0
    samples = 8 * max(abs(dr), abs(dc)) + 1
    for s in range(samples):  # the cells of sight_line_cells, visited without building the array
        t = s / (samples - 1) if samples > 1 else 0.0
        for er in (-SIGHT_MARGIN, SIGHT_MARGIN):
            r = r0 + int(np.floor(t * dr + er + 0.5))
            for ec in (-SIGHT_MARGIN, SIGHT_MARGIN):
                c = c0 + int(np.floor(t * dc + ec + 0.5))
                if r < 0 or r >= rows or c < 0 or c >= cols or not free[r, c]:
                    return False
    return True
