"""The pose filter that fuses visual fixes with the device's odometry, on exact synthetic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from evac.core.camera import Camera
from evac.core.geometry import project
from evac.localize.fusion import DriftModel, PoseFilter
from evac.localize.pose import perturbed, pose_difference, pose_information

CAMERA = Camera(width=640, height=480, fx=500.0, fy=500.0, cx=320.0, cy=240.0)
LOOKING_NORTH = np.array([[1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, -1.0, 0.0, 1.6], [0, 0, 0, 1]])
"""Camera-to-world: at (2, 3), eye height, optical axis along +y (OpenCV axes: x right, y down)."""


def information_of(world_from_cam: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The information of a pose seeing ``points`` (exact pixels, octave 0)."""
    cam_from_world = np.linalg.inv(world_from_cam)
    uv, _ = project(CAMERA, cam_from_world, points)
    return pose_information(cam_from_world, uv, points, np.zeros(len(points)), CAMERA)


def wall_ahead(world_from_cam: np.ndarray, *, distance_m: float, width_m: float) -> np.ndarray:
    """Points on a flat wall ``distance_m`` ahead of the camera, ``width_m`` wide (a wall seen straight on)."""
    rng = np.random.default_rng(0)
    local = np.column_stack([rng.uniform(-width_m / 2, width_m / 2, 200), rng.uniform(-0.4, 0.4, 200),
                             np.full(200, distance_m)])
    return local @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def error(pose: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(m, deg) between two camera-to-world poses."""
    return pose_difference(np.linalg.inv(pose), np.linalg.inv(truth))


def test_a_turn_and_a_shift_that_a_flat_wall_cannot_tell_apart_are_held_by_the_odometry():
    """A fix on a wall seen straight on, off along its poorly constrained direction (a turn plus a sideways
    shift that explain the image almost equally), is pulled back to where the odometry carried a good fix."""
    wall = wall_ahead(LOOKING_NORTH, distance_m=4.0, width_m=1.0)
    information = information_of(LOOKING_NORTH, wall)
    scaled = np.diag([np.radians(1.0)] * 3 + [0.1] * 3)  # 1 deg against 10 cm
    values, vectors = np.linalg.eigh(scaled @ information @ scaled)
    weakest = scaled @ vectors[:, 0]
    wrong = perturbed(LOOKING_NORTH, 0.4 * weakest / np.linalg.norm(weakest[3:]))  # 0.4 m off
    assert error(wrong, LOOKING_NORTH)[0] == pytest.approx(0.4, rel=1e-3)
    filtered = PoseFilter.from_fix(LOOKING_NORTH, information_of(LOOKING_NORTH, wall_all_around()),
                                   drift=DriftModel())
    filtered.predict(np.eye(4), dt_s=0.2)  # standing still: the odometry does not move
    fused = filtered.fuse(wrong, information_of(wrong, wall))
    assert error(fused, LOOKING_NORTH)[0] < 0.1


def wall_all_around() -> np.ndarray:
    """Points at many depths across the whole view of ``LOOKING_NORTH``: a well-constrained fix."""
    rng = np.random.default_rng(1)
    local = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-1.5, 1.5, 300), rng.uniform(2, 9, 300)])
    return local @ LOOKING_NORTH[:3, :3].T + LOOKING_NORTH[:3, 3]


def walk_north(steps: int, *, step_m: float = 0.28) -> list[np.ndarray]:
    """Camera-to-world poses of a walk from ``LOOKING_NORTH`` straight ahead."""
    poses = []
    for k in range(steps + 1):
        pose = LOOKING_NORTH.copy()
        pose[1, 3] += step_m * k
        poses.append(pose)
    return poses


def motions(poses: list[np.ndarray]) -> list[np.ndarray]:
    """Each pose in the previous one's camera frame (what an odometry reports)."""
    return [np.linalg.inv(a) @ b for a, b in zip(poses, poses[1:])]


def test_well_constrained_fixes_remove_the_odometry_drift():
    """Carried 20 m by odometry that drifted 0.3 m sideways and 2 deg, the filter returns to the truth within a
    few well-constrained fixes: the odometry does not hold a drifted pose against the map."""
    truth = walk_north(71)
    drifted = [perturbed(pose, np.array([0.0, 0.0, np.radians(2.0) * k / 71, 0.3 * k / 71, 0.0, 0.0]))
               for k, pose in enumerate(truth)]
    filtered = PoseFilter.from_fix(truth[0], information_of(truth[0], wall_all_around()), drift=DriftModel())
    for motion in motions(drifted):
        filtered.predict(motion, dt_s=0.2)
    assert error(filtered.pose, truth[-1])[0] == pytest.approx(0.3, abs=1e-6)
    points = wall_all_around() + truth[-1][:3, 3] - LOOKING_NORTH[:3, 3]
    fixes = 0
    while error(filtered.pose, truth[-1])[0] > 0.02 or error(filtered.pose, truth[-1])[1] > 0.2:
        filtered.predict(np.eye(4), dt_s=0.2)
        filtered.fuse(truth[-1], information_of(truth[-1], points))
        fixes += 1
        assert fixes <= 5


def test_the_odometry_scale_error_is_learnt_from_the_fixes():
    """An odometry that reports 10 % too short a distance: fixed every step on a 20 m walk, the filter learns
    the scale and its predictions come within a centimetre of the truth (they start 2.8 cm short per step)."""
    truth = walk_north(71)
    short = [np.array(m) for m in motions(truth)]
    for motion in short:
        motion[:3, 3] *= 0.9
    filtered = PoseFilter.from_fix(truth[0], information_of(truth[0], wall_all_around()), drift=DriftModel())
    misses = []
    for k, motion in enumerate(short, start=1):
        predicted = filtered.predict(motion, dt_s=0.2)
        misses.append(error(predicted, truth[k])[0])
        points = wall_all_around() + truth[k][:3, 3] - LOOKING_NORTH[:3, 3]
        filtered.fuse(truth[k], information_of(truth[k], points))
    assert misses[0] == pytest.approx(0.028, abs=1e-3)
    assert max(misses[-10:]) < 0.01
    assert filtered.scale_error == pytest.approx(1 / 0.9 - 1, abs=0.02)


def test_a_heading_error_grows_the_position_uncertainty_along_the_walk():
    """A heading error at one frame moves the next frames sideways: after a 2 m step along x, the centre's
    y variance grows by the heading variance times 4 m^2 (plus the drift of the step)."""
    drift = DriftModel()
    heading = np.radians(1.0) ** 2
    filtered = PoseFilter(pose=LOOKING_NORTH.copy(), scale_error=0.0,
                          covariance=np.diag([0, 0, heading, 0, 0, 0, 0]) + 1e-12, drift=drift)
    sideways = np.eye(4)
    sideways[0, 3] = 2.0  # the camera's x is the world's
    filtered.predict(sideways, dt_s=1.0)
    noise = drift.process_noise(walked_m=2.0, dt_s=1.0)
    assert filtered.covariance[4, 4] == pytest.approx(heading * 4.0 + noise[4, 4], rel=1e-6)
    assert filtered.covariance[3, 3] == pytest.approx(noise[3, 3], rel=1e-3)  # along the step: no change
