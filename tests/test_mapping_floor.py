"""The floor height of a map: the floor plane when the points show one, a named fallback when they do not."""

from __future__ import annotations

import numpy as np
import pytest

from evac.core.errors import AlignmentError
from evac.mapping import alignment as align
from evac.mapping.build import _align

EYE_M = 1.65
"""True camera height above the floor of the scene below (m)."""
MAP_Z = -0.4
"""Height of the cameras in the map's own frame before the floor step (an anchored SfM map has no floor)."""


def _scene(plan, *, with_floor: bool, map_z: float = MAP_Z, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cameras walking the small floor's free cells at ``map_z``, points on the walls (and on the floor).

    Returns (poses (n, 4, 4), points (m, 3) in the map frame, true camera heights (n,)).
    """
    rng = np.random.default_rng(seed)
    free = np.argwhere(plan.free)
    cells = free[rng.choice(len(free), 40, replace=False)]
    xy = plan.cell_to_world(cells[:, 0], cells[:, 1])
    poses = np.repeat(np.eye(4)[None], len(xy), axis=0)
    poses[:, :3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float).T  # looking along +y, z up
    poses[:, :2, 3], poses[:, 2, 3] = xy, map_z
    walls = np.argwhere(~plan.free)
    wall_xy = plan.cell_to_world(*walls[rng.choice(len(walls), 3000)].T)
    points = [np.column_stack([wall_xy, rng.uniform(0.3, 2.2, len(wall_xy))])]
    if with_floor:
        near = xy[rng.integers(0, len(xy), 2000)] + rng.normal(0, 1.0, (2000, 2))
        near = near[plan.is_free(near)]
        points.append(np.column_stack([near, rng.normal(0, 0.005, len(near))]))
    points = np.concatenate(points)
    points[:, 2] += map_z - EYE_M  # into the map frame: the cameras at map_z
    return poses, points, np.full(len(poses), EYE_M)


def test_the_floor_plane_sets_the_height(small_plan):
    poses, points, heights = _scene(small_plan, with_floor=True)
    found = align.floor(poses, points, plan=small_plan)
    assert found.method == "floor-plane"
    assert found.apply_poses(poses)[:, 2, 3] == pytest.approx(heights, abs=0.01)


def test_an_anchored_map_without_floor_points_gets_the_camera_height_prior(small_plan):
    poses, points, heights = _scene(small_plan, with_floor=False)
    anchors = np.array([[0, *poses[0, :2, 3]], [1, *poses[1, :2, 3]], [2, *poses[2, :2, 3]]])
    placed = _align(poses, points, small_plan, align.MapAlignmentConfig(), anchor_rows=anchors,
                    anchor_positions=None, warped=True)
    assert "camera-height-prior" in placed.method
    z = placed.apply_poses(poses)[:, 2, 3]
    assert np.median(z) == pytest.approx(align.CAMERA_HEIGHT_M, abs=1e-9)
    assert np.median(np.abs(z - heights)) < 0.1  # never the 2 m of leaving the cameras at the map's own height


def test_floorplan_frame_poses_without_floor_keep_their_heights(small_plan):
    poses, points, heights = _scene(small_plan, with_floor=False, map_z=EYE_M)  # device poses = floorplan poses
    placed = _align(poses, points, small_plan, align.MapAlignmentConfig(), anchor_rows=None,
                    anchor_positions=None, warped=False)
    assert "device-z" in placed.method
    assert placed.apply_poses(poses)[:, 2, 3] == pytest.approx(heights, abs=1e-6)


def test_no_floor_and_no_prior_stops_the_build(small_plan):
    poses, points, _ = _scene(small_plan, with_floor=False)
    with pytest.raises(AlignmentError, match="no floor plane"):
        align.floor(poses, points, align.MapAlignmentConfig(camera_height_m=None), plan=small_plan)
