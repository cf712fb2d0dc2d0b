"""Overview picture of a map: floorplan, map points (coloured by height) and the keyframe trajectory."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from evac.floorplan import Floorplan  # noqa: E402
from evac.mapping.bundle import MapBundle  # noqa: E402
from evac.mapping.selfcheck import SelfCheck  # noqa: E402


def plot_overview(bundle: MapBundle, plan: Floorplan, path: str | Path, *, max_points: int = 60_000,
                  check: SelfCheck | None = None) -> Path:
    """Write a PNG of the map over the floorplan.

    Arguments:
        bundle: the map (floorplan frame).
        plan: the floorplan it is aligned to.
        path: output PNG.
        max_points: at most this many map points are drawn (evenly subsampled).
        check: a failed self-check: its wall crossings and off-floor keyframes are marked, its failures
            are the title.
    Returns:
        The PNG path.
    """
    path = Path(path)
    width, height = plan.size_m
    figure, axes = plt.subplots(figsize=(min(16, 4 + width / 4), min(16, 1 + height / 4)), dpi=110)
    axes.imshow(plan.free, cmap="gray", extent=plan.extent, origin="upper", vmin=-0.5, vmax=1.2)
    step = max(1, bundle.num_points // max_points)
    xyz = bundle.points_xyz[::step]
    dots = axes.scatter(xyz[:, 0], xyz[:, 1], c=xyz[:, 2], s=0.5, cmap="viridis", vmin=0, vmax=3, linewidths=0)
    centres = bundle.keyframe_poses[:, :3, 3]
    axes.plot(centres[:, 0], centres[:, 1], "-", color="tab:red", lw=0.8)
    axes.plot(centres[:, 0], centres[:, 1], ".", color="tab:red", ms=2)
    figure.colorbar(dots, ax=axes, shrink=0.7, label="point height z (m)")
    title = (f"{bundle.num_keyframes} keyframes, {bundle.num_points} map points; "
             f"wall residual {bundle.stats.get('alignment_residual_m', float('nan')):.3f} m")
    if check is not None and not check.passed:
        for start, end in check.crossings:
            axes.plot([start[0], end[0]], [start[1], end[1]], "-", color="magenta", lw=2.5)
        axes.plot(check.off_floor_xy[:, 0], check.off_floor_xy[:, 1], "x", color="magenta", ms=5)
        title = "SELF-CHECK FAILED (magenta: steps through walls, keyframes off the floor)\n" + \
            "\n".join(check.failures)
    axes.set_title(title, fontsize=9 if check is not None else None)
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_xlim(plan.extent[0], plan.extent[1])
    axes.set_ylim(plan.extent[2], plan.extent[3])
    axes.set_aspect("equal")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    plt.close(figure)
    return path
