"""Walking-speed model for ETA estimates: free walking at 1.34 m/s, slowed by crowd density.

Speed follows Weidmann's fundamental diagram for pedestrians,
``v(rho) = v0 * (1 - exp(-1.913 * (1 / rho - 1 / rho_max)))``, with ``v0 = 1.34 m/s``,
``rho_max = 5.4 people/m^2`` and ``rho`` the crowd density in people/m^2 (from the
paper's density via :func:`density.people_per_m2`), floored at ``min_speed``
so a jammed cell delays but never blocks. The ETA of a path is the sum over its
moves of ``length / v(rho of the cell entered)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.routing.grid import GridGraph


@dataclass(frozen=True)
class WalkingModel:
    """Weidmann's speed-density relation.

    Attributes:
        free_speed: walking speed in an empty corridor, m/s.
        jam_density: density at which the crowd stops, people/m^2.
        shape: Weidmann's gamma, people/m^2.
        min_speed: lower bound on speed, m/s.
    """

    free_speed: float = 1.34
    jam_density: float = 5.4
    shape: float = 1.913
    min_speed: float = 0.1

    def speed(self, people_per_m2: np.ndarray) -> np.ndarray:
        """Walking speed (m/s) at a crowd density (people/m^2)."""
        rho = np.maximum(np.asarray(people_per_m2, dtype=float), 1e-9)
        v = self.free_speed * (1.0 - np.exp(-self.shape * (1.0 / rho - 1.0 / self.jam_density)))
        return np.clip(v, self.min_speed, self.free_speed)


def walk_eta_s(graph: GridGraph, walk: np.ndarray, length: np.ndarray,
               people_per_m2: np.ndarray | None, *, model: WalkingModel = WalkingModel()) -> np.ndarray:
    """ETA in seconds of padded node walks (N, L) under per-node crowd densities (n,) or None."""
    walk = np.atleast_2d(walk)
    xy = graph.node_xy(np.maximum(walk, 0))
    step_m = np.linalg.norm(np.diff(xy, axis=1), axis=2)
    crowd = np.zeros(graph.nodes) if people_per_m2 is None else np.asarray(people_per_m2, dtype=float)
    seconds = step_m / model.speed(crowd[np.maximum(walk[:, 1:], 0)])
    seconds[np.arange(walk.shape[1] - 1)[None, :] >= np.asarray(length)[:, None] - 1] = 0.0
    return seconds.sum(axis=1)
