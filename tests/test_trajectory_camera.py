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


FR3 = Camera(width=640, height=480, fx=535.4, fy=539.2, cx=320.1, cy=247.6, dist=np.array([0.1, -0.2, 0.0, 0.0, 0.05]))


@pytest.mark.parametrize("text", [
    # ROS camera_info (camera_calibration_parsers)
    "image_width: 640\nimage_height: 480\ncamera_name: fr3\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
    "  data: [535.4, 0, 320.1, 0, 539.2, 247.6, 0, 0, 1]\ndistortion_model: plumb_bob\n"
    "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.1, -0.2, 0.0, 0.0, 0.05]\n",
    # sensor_msgs/CameraInfo dump
    "height: 480\nwidth: 640\ndistortion_model: plumb_bob\nD: [0.1, -0.2, 0.0, 0.0, 0.05]\n"
    "K: [535.4, 0.0, 320.1, 0.0, 539.2, 247.6, 0.0, 0.0, 1.0]\n",
    # plain, K as rows
    "width: 640\nheight: 480\nK: [[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1]]\ndist: [0.1, -0.2, 0.0, 0.0, 0.05]\n",
    # plain fx fy cx cy
    "width: 640\nheight: 480\nfx: 535.4\nfy: 539.2\ncx: 320.1\ncy: 247.6\ndist: [0.1, -0.2, 0.0, 0.0, 0.05]\n",
])
def test_camera_formats_read_the_same_intrinsics(tmp_path, text):
    (tmp_path / "camera.yaml").write_text(text)
    back = read_camera(tmp_path / "camera.yaml")
    assert np.allclose(back.K, FR3.K) and np.allclose(back.dist, FR3.dist) and (back.width, back.height) == (640, 480)


def test_the_tum_dataset_camera_file_reads(tum_office):
    back = read_camera(tum_office / "camera.yaml")
    assert (back.fx, back.fy, back.cx, back.cy) == (535.4, 539.2, 320.1, 247.6) and not back.has_distortion


@pytest.mark.parametrize("text", ["width: 640\nheight: 480\nfx: 500\n", "just text\n", "K: [1, 2, 3]\n"])
def test_camera_errors_name_the_formats(tmp_path, text):
    (tmp_path / "camera.yaml").write_text(text)
    with pytest.raises(CameraError, match="OpenCV FileStorage.*ROS camera_info.*plain YAML"):
        read_camera(tmp_path / "camera.yaml")
