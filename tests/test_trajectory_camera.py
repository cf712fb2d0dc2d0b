"""TUM trajectories and OpenCV camera files round-trip and reject bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.core.camera import Camera, CameraError, read_camera, write_camera
from evac.core.trajectory import Trajectory, TrajectoryError, read_tum, write_tum
from truth import assert_poses_close


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.uniform(-50, 50, (n, 3))
    return poses


def test_tum_round_trip(tmp_path):
    trajectory = Trajectory(timestamps=np.arange(5) / 30.0, poses=_random_poses(5))
    back = read_tum(write_tum(tmp_path / "t.txt", trajectory))
    assert_poses_close(back.poses, trajectory.poses, translation_m=1e-5, rotation_deg=1e-3)
    found, _ = back.at(np.array([2 / 30.0, 0.5]))
    assert found.tolist() == [True, False]


def test_tum_rejects_bad_rows(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0.0 1 2 3 0 0 0\n")
    with pytest.raises(TrajectoryError, match="expected 8 finite numbers"):
        read_tum(bad)
    bad.write_text("0.0 1 2 3 0 0 0 2\n")
    with pytest.raises(TrajectoryError, match="unit length"):
        read_tum(bad)


def test_camera_round_trip(tmp_path):
    camera = Camera(width=640, height=480, fx=500.0, fy=501.0, cx=319.5, cy=239.5,
                    dist=np.array([0.1, -0.05, 0.001, 0.002]))
    back = read_camera(write_camera(tmp_path / "camera.yaml", camera))
    assert np.allclose(back.K, camera.K) and np.allclose(back.dist, camera.dist)
    assert (back.width, back.height) == (640, 480)


def test_camera_rejects_nonsense(tmp_path):
    with pytest.raises(CameraError, match="invalid intrinsics"):
        Camera(width=640, height=480, fx=-1.0, fy=500.0, cx=320.0, cy=240.0)
    with pytest.raises(CameraError, match="not found"):
        read_camera(tmp_path / "none.yaml")
