"""One-shot density maps: positions -> the paper's density grid."""

from __future__ import annotations

import numpy as np

from evac.density.kernel import GAMMA, DensityKernel, build_kernel
from evac.density.splat import splat_counts
from evac.floorplan.model import Floorplan

_KERNELS: dict[tuple[str, float, float], DensityKernel] = {}
_MAX_CACHED = 8


def kernel_for(plan: Floorplan, *, gamma: float = GAMMA, radius_m: float = 2.0) -> DensityKernel:
    """The floorplan's kernel, built on first use and cached by floorplan checksum."""
    key = (plan.checksum(), float(gamma), float(radius_m))
    if key not in _KERNELS:
        if len(_KERNELS) >= _MAX_CACHED:
            _KERNELS.pop(next(iter(_KERNELS)))
        _KERNELS[key] = build_kernel(plan, gamma=gamma, radius_m=radius_m)
    return _KERNELS[key]


def node_density(kernel: DensityKernel, positions_xy: np.ndarray,
                 *, weights: np.ndarray | None = None) -> np.ndarray:
    """Density at every free-cell node for people at ``positions_xy`` (N, 2) metres."""
    counts = splat_counts(kernel.plan, kernel.node_of_cell, positions_xy, weights=weights)
    return kernel.node_density(counts)


def density_grid(plan: Floorplan, positions_xy: np.ndarray, *, gamma: float = GAMMA,
                 radius_m: float = 2.0, weights: np.ndarray | None = None) -> np.ndarray:
    """The paper's density map for people at ``positions_xy``.

    Arguments:
        plan: the floorplan.
        positions_xy: (N, 2) world metres; people in walls or off the map are ignored.
        gamma: the paper's gain.
        radius_m: half-width of the kernel's square patch, metres.
        weights: optional (N,) weight per person.

    Returns:
        (rows, cols) float grid, 0 in walls.
    """
    kernel = kernel_for(plan, gamma=gamma, radius_m=radius_m)
    return kernel.to_grid(node_density(kernel, positions_xy, weights=weights))


def people_per_m2(density: np.ndarray, *, gamma: float = GAMMA) -> np.ndarray:
    """Convert the paper's density into people per square metre.

    One person's kernel ``gamma / sqrt(2 pi) * exp(-d^2 / 2)`` integrates to
    ``gamma * sqrt(2 pi)`` over the plane, so dividing by that gives a crowd
    density in people/m^2 (exact away from walls for the untruncated kernel).
    """
    return np.asarray(density) / (gamma * np.sqrt(2.0 * np.pi))
