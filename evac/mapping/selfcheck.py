"""A map checks itself against the floorplan and its own anchors before it is written.

A wrong map (structure from motion gone astray, anchors that disagree with the walk) looks like a
map: keyframes, points, a bundle. What gives it away is the floorplan: its camera path goes
through walls and off the floor, its points miss the walls, its anchors are far from where the
path puts them, the camera floats at the wrong height. :func:`check_map` measures each of those;
:func:`evac.mapping.build.main` writes no bundle for a map that fails (it writes the overview
picture, with the failures marked, beside the folder it would have written) and records the
check in the bundle of one that passes; :func:`require_passed` is what ``evac localize`` and
``evac serve`` call to refuse a bundle that did not pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from evac.core.errors import EvacError
from evac.floorplan import Floorplan


class MapCheckError(EvacError):
    """A map that failed its self-check, or a bundle that has not passed one."""


@dataclass(frozen=True, kw_only=True)
class SelfCheckConfig:
    """Limits a map must keep to be written.

    Chosen on none of the generated floors the results report: from the bundled small floor's 40 s test
    clip (device poses + anchors every 4 s passes; the same anchors shuffled fails on the anchor residual
    and the steps through walls) and from the measured school maps of docs/results/mapping.md (wall
    residual 3.7-6.0 cm for good device-pose and SfM maps; 1.05 m, with the path through walls
    everywhere, for the SfM map that was 15.8 m off), with room on both sides. The values measured on
    the generated floors are in docs/results/localization.md.

    Attributes:
        max_crossing_fraction: share of consecutive keyframe pairs whose straight step crosses a wall.
        max_off_floor_fraction: share of keyframes farther than ``off_floor_m`` from walkable floor.
        off_floor_m: how far (m) from walkable floor a camera may be (it stands close to walls).
        max_wall_residual_m: median distance (m) of the map's wall points to the floorplan's walls.
        max_anchor_residual_m: 90th percentile of the anchors' distance (m) from the map's camera path
            at their frames.
        camera_height_m: (min, max) median camera height above the floor (m): a hand or a head.
        max_height_spread_m: spread (m, 5th to 95th percentile) of the camera heights: one floor.
        max_step_gap_s: keyframes further apart in time than this (s) are not tested as one step.
        detour_window_m: a step crosses a wall when its two ends are not connected by free floor within
            its bounding box grown by this (m) (a step through a door passes the check).
    """

    max_crossing_fraction: float = 0.02
    max_off_floor_fraction: float = 0.02
    off_floor_m: float = 0.5
    max_wall_residual_m: float = 0.2
    max_anchor_residual_m: float = 0.5
    camera_height_m: tuple[float, float] = (0.8, 2.4)
    max_height_spread_m: float = 0.6
    max_step_gap_s: float = 5.0
    detour_window_m: float = 2.0


@dataclass
class SelfCheck:
    """What :func:`check_map` measured, and whether the map passed.

    Attributes:
        steps: consecutive keyframe pairs tested.
        crossings: (n, 2, 2) the steps that cross a wall, as (start, end) floorplan xy.
        off_floor: (K,) True for keyframes off the walkable floor; ``off_floor_xy`` (m, 2) where they are.
        wall_residual_m, anchor_residuals_m, camera_height_m, height_spread_m: as in :class:`SelfCheckConfig`.
        failures: one sentence per broken limit.
    """

    steps: int
    crossings: np.ndarray
    off_floor: np.ndarray
    off_floor_xy: np.ndarray
    wall_residual_m: float
    anchor_residuals_m: np.ndarray
    camera_height_m: float
    height_spread_m: float
    failures: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """True when no limit was broken."""
        return not self.failures

    def summary(self) -> dict[str, Any]:
        """The record kept in the bundle's manifest (``stats.selfcheck``) and printed by the build."""
        residuals = self.anchor_residuals_m
        return {"passed": self.passed, "failures": list(self.failures),
                "crossing_fraction": round(len(self.crossings) / max(self.steps, 1), 4),
                "crossing_steps": len(self.crossings),
                "off_floor_fraction": round(float(self.off_floor.mean()) if len(self.off_floor) else 0.0, 4),
                "wall_residual_m": _rounded(self.wall_residual_m),
                "anchors": len(residuals),
                "anchor_residual_median_m": _rounded(np.median(residuals)) if len(residuals) else None,
                "anchor_residual_p90_m": _rounded(np.percentile(residuals, 90)) if len(residuals) else None,
                "camera_height_m": _rounded(self.camera_height_m),
                "height_spread_m": _rounded(self.height_spread_m)}


def check_map(positions: np.ndarray, timestamps: np.ndarray, plan: Floorplan, *, wall_residual_m: float,
              anchor_xy: np.ndarray | None = None, anchor_timestamps: np.ndarray | None = None,
              config: SelfCheckConfig = SelfCheckConfig()) -> SelfCheck:
    """Check a map's camera path (floorplan frame) against the floorplan and the anchors.

    Arguments:
        positions: (K, 3) keyframe camera centres.
        timestamps: (K,) their times (s).
        plan: the floorplan.
        wall_residual_m: the alignment's wall residual (median distance of wall points to walls).
        anchor_xy: (n, 2) floorplan positions of the anchors, or None.
        anchor_timestamps: (n,) their frames' times.
        config: the limits.
    """
    order = np.argsort(timestamps)
    xy, stamps = positions[order, :2], timestamps[order]
    distance_m, nearest = _distance_to_floor(plan)
    steps = np.flatnonzero(np.diff(stamps) <= config.max_step_gap_s)
    crossing = np.array([i for i in steps if _crosses_wall(xy[i], xy[i + 1], plan, nearest, config)], dtype=int)
    off_floor = _floor_distance(xy, plan, distance_m) > config.off_floor_m
    residuals = np.zeros(0)
    if anchor_xy is not None and len(anchor_xy):
        near = np.abs(anchor_timestamps[:, None] - stamps[None, :]).min(axis=1) <= config.max_step_gap_s
        at = np.stack([np.interp(anchor_timestamps[near], stamps, xy[:, axis]) for axis in range(2)], axis=1)
        residuals = np.linalg.norm(at - anchor_xy[near], axis=1)
    heights = positions[:, 2]
    check = SelfCheck(steps=len(steps), crossings=np.stack([xy[crossing], xy[crossing + 1]], axis=1),
                      off_floor=off_floor, off_floor_xy=xy[off_floor],
                      wall_residual_m=float(wall_residual_m), anchor_residuals_m=residuals,
                      camera_height_m=float(np.median(heights)),
                      height_spread_m=float(np.percentile(heights, 95) - np.percentile(heights, 5)))
    check.failures = _failures(check, config)
    return check


def _failures(check: SelfCheck, config: SelfCheckConfig) -> list[str]:
    """One sentence per broken limit."""
    failures = []
    crossing = len(check.crossings) / max(check.steps, 1)
    if crossing > config.max_crossing_fraction:
        failures.append(f"the camera path crosses walls in {crossing:.1%} of its steps "
                        f"(limit {config.max_crossing_fraction:.0%})")
    off = float(check.off_floor.mean()) if len(check.off_floor) else 0.0
    if off > config.max_off_floor_fraction:
        failures.append(f"{off:.1%} of the keyframes are more than {config.off_floor_m:g} m off the walkable floor "
                        f"(limit {config.max_off_floor_fraction:.0%})")
    if not check.wall_residual_m <= config.max_wall_residual_m:
        failures.append(f"the map's walls are {check.wall_residual_m:.2f} m from the floorplan's (median; "
                        f"limit {config.max_wall_residual_m:g} m)")
    if len(check.anchor_residuals_m):
        p90 = float(np.percentile(check.anchor_residuals_m, 90))
        if p90 > config.max_anchor_residual_m:
            failures.append(f"the anchors are up to {p90:.2f} m from the map's camera path (90th percentile; "
                            f"limit {config.max_anchor_residual_m:g} m)")
    low, high = config.camera_height_m
    if not low <= check.camera_height_m <= high:
        failures.append(f"the camera is {check.camera_height_m:.2f} m above the floor (median; expected "
                        f"{low:g}-{high:g} m)")
    if check.height_spread_m > config.max_height_spread_m:
        failures.append(f"the camera height varies by {check.height_spread_m:.2f} m (5-95 %; limit "
                        f"{config.max_height_spread_m:g} m)")
    return failures


def _distance_to_floor(plan: Floorplan) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: distance (m) to the nearest free cell, and that cell's (row, col) (2, rows, cols)."""
    distance, nearest = ndimage.distance_transform_edt(~plan.free, return_indices=True)
    return distance * plan.resolution, nearest


def _floor_distance(xy: np.ndarray, plan: Floorplan, distance_m: np.ndarray) -> np.ndarray:
    """(K,) distance (m) of points from walkable floor, points off the grid included."""
    rows, cols = plan.shape
    row, col = plan.world_to_cell(xy)
    inside_row, inside_col = np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)
    outside = np.hypot(row - inside_row, col - inside_col) * plan.resolution
    return distance_m[inside_row, inside_col] + outside


def _crosses_wall(a: np.ndarray, b: np.ndarray, plan: Floorplan, nearest: np.ndarray,
                  config: SelfCheckConfig) -> bool:
    """True when the straight step a -> b passes through a wall that free floor nearby does not go round."""
    length = float(np.linalg.norm(b - a))
    samples = a + np.linspace(0.0, 1.0, max(2, int(np.ceil(2 * length / plan.resolution)) + 1))[:, None] * (b - a)
    if plan.is_free(samples).all():
        return False
    rows, cols = plan.shape
    row, col = plan.world_to_cell(np.stack([a, b]))
    row, col = np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)
    row, col = nearest[0][row, col], nearest[1][row, col]  # a camera beside a wall: its nearest floor cell
    pad = int(np.ceil(config.detour_window_m / plan.resolution))
    r0, r1 = max(int(row.min()) - pad, 0), min(int(row.max()) + pad + 1, rows)
    c0, c1 = max(int(col.min()) - pad, 0), min(int(col.max()) + pad + 1, cols)
    labels, _ = ndimage.label(plan.free[r0:r1, c0:c1])
    return bool(labels[row[0] - r0, col[0] - c0] != labels[row[1] - r0, col[1] - c0])


def require_passed(stats: dict[str, Any], where: str | Path) -> None:
    """Refuse a bundle whose statistics (``MapBundle.stats``, the manifest's ``stats``) record no passed
    self-check.

    Raises:
        MapCheckError: naming the failures (or the missing record) and what to do.
    """
    record = stats.get("selfcheck")
    if record is None:
        raise MapCheckError(f"map bundle {where} records no self-check (built by an older evac?): rebuild it with "
                            "'evac map build'")
    if not record.get("passed"):
        raise MapCheckError(f"map bundle {where} did not pass its self-check: {'; '.join(record.get('failures', []))}")


def _rounded(value: float) -> float | None:
    return round(float(value), 4) if np.isfinite(value) else None
