"""Population density maps: the paper's Gaussian patch kernel, wall-aware, from positions in metres."""

from evac.density.grid import density_grid, kernel_for, node_density, people_per_m2
from evac.density.kernel import GAMMA, DensityKernel, build_kernel
from evac.density.live import DensityMap, Report

__all__ = ["GAMMA", "DensityKernel", "DensityMap", "Report", "build_kernel", "density_grid", "kernel_for",
           "node_density", "people_per_m2"]
