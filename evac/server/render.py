"""Fast images for the API: the floor as a picture and the live density heatmap (OpenCV, no matplotlib)."""

from __future__ import annotations

import cv2
import numpy as np

from evac.floorplan.model import Floorplan

FLOOR_GREY = 235
WALL_GREY = 60


def floor_png(plan: Floorplan) -> bytes:
    """PNG of the floor: light where people can walk, dark walls; row 0 is the top (north)."""
    image = np.where(plan.free, FLOOR_GREY, WALL_GREY).astype(np.uint8)
    return encode_png(image)


def density_png(plan: Floorplan, grid: np.ndarray, *, scale: int = 4) -> bytes:
    """PNG heatmap of a density grid over the floor (inferno colours; 0 shows the floor).

    Arguments:
        plan: the floorplan the grid belongs to.
        grid: (rows, cols) density.
        scale: pixels per cell.
    """
    peak = float(grid.max()) if grid.size and grid.max() > 0 else 1.0
    level = np.clip(grid / peak * 255.0, 0, 255).astype(np.uint8)
    heat = cv2.applyColorMap(level, cv2.COLORMAP_INFERNO)
    base = np.where(plan.free, FLOOR_GREY, WALL_GREY).astype(np.uint8)
    image = np.repeat(base[..., None], 3, axis=2)
    alpha = np.clip(grid / peak * 3.0, 0.0, 1.0)[..., None] * plan.free[..., None]
    image = (image * (1 - alpha) + heat * alpha).astype(np.uint8)
    image = cv2.resize(image, (grid.shape[1] * scale, grid.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    return encode_png(image)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit image (grey or BGR)."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return data.tobytes()
