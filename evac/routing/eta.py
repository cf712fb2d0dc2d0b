"""Walking-speed model for ETA estimates: free walking at 1.34 m/s, slowed by crowd density.

Speed follows Weidmann's fundamental diagram for pedestrians,
``v(rho) = v0 * (1 - exp(-1.913 * (1 / rho - 1 / rho_max)))``, with ``v0 = 1.34 m/s``,
``rho_max = 5.4 people/m^2`` and ``rho`` the crowd density in people/m^2 (from the
paper's density via :func:`evac.density.people_per_m2`), floored at ``ETA_MIN_SPEED_MPS``
so a jammed cell delays but never blocks. The ETA of a path is the sum over its
moves of ``length / v(rho of the cell entered)``.
"""

from __future__ import annotations

import numpy as np

from evac.routing.gait import Weidmann
from evac.routing.grid import GridGraph

ETA_MIN_SPEED_MPS = 0.1
"""Floor of the walking speed in an ETA: a jammed stretch still moves."""


def eta_speed(model: Weidmann, people_per_m2: np.ndarray) -> np.ndarray:
    """Walking speed (m/s) for ETAs: Weidmann's speed at the crowd density, at least ``ETA_MIN_SPEED_MPS``."""
    return np.maximum(model.speed(people_per_m2), ETA_MIN_SPEED_MPS)


def walk_eta_s(graph: GridGraph, walk: np.ndarray, length: np.ndarray,
               people_per_m2: np.ndarray | None, *, model: Weidmann = Weidmann()) -> np.ndarray:
    """ETA in seconds of padded node walks (N, L) under per-node crowd densities (n,) or None."""
    walk = np.atleast_2d(walk)
    xy = graph.node_xy(np.maximum(walk, 0))
    step_m = np.linalg.norm(np.diff(xy, axis=1), axis=2)
    crowd = np.zeros(graph.nodes) if people_per_m2 is None else np.asarray(people_per_m2, dtype=float)
    seconds = step_m / eta_speed(model, crowd[np.maximum(walk[:, 1:], 0)])
    seconds[np.arange(walk.shape[1] - 1)[None, :] >= np.asarray(length)[:, None] - 1] = 0.0
    return seconds.sum(axis=1)
