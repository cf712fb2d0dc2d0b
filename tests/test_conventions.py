"""Device pose conventions against poses written out by hand in each engine's axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evac.core.conventions import Convention, ConventionError, from_project, to_project
from evac.core.trajectory import pose_matrix
from truth import assert_poses_close

S = math.sqrt(0.5)
PROJECT_POSITION = [1.0, 2.0, 1.5]
"""A camera 1.5 m above the floor at (1, 2), upright, looking along the floorplan's +x (heading 0)."""
PROJECT_ROTATION = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
"""Its OpenCV axes in world coordinates (columns): right = -y, down = -z, forward = +x."""

ENGINE_POSES = {
    # Unity: x = floor x, y = up, z = floor y (left-handed); the camera looks +z, so facing +x is a yaw of
    # +90 degrees about y: quaternion (0, sin 45, 0, cos 45).
    Convention.UNITY: ([1.0, 1.5, 2.0], [0.0, S, 0.0, S]),
    # ARKit/ARCore/OpenXR: x = floor x, y = up, z = -floor y; the camera looks -z, so facing +x is a yaw of
    # -90 degrees about y.
    Convention.ARKIT: ([1.0, 1.5, -2.0], [0.0, -S, 0.0, S]),
    Convention.ARCORE: ([1.0, 1.5, -2.0], [0.0, -S, 0.0, S]),
    Convention.OPENXR: ([1.0, 1.5, -2.0], [0.0, -S, 0.0, S]),
}


def project_pose() -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = PROJECT_ROTATION, PROJECT_POSITION
    return pose


@pytest.mark.parametrize("convention", list(ENGINE_POSES))
def test_an_engine_pose_written_by_hand_converts_to_the_project_pose_and_back(convention):
    position, quaternion = ENGINE_POSES[convention]
    converted = pose_matrix(*to_project(convention, position, quaternion))
    assert_poses_close(converted, project_pose(), translation_m=1e-9, rotation_deg=1e-4)
    back_position, back_quaternion = from_project(convention, converted[:3, 3], to_project(convention, position,
                                                                                            quaternion)[1])
    np.testing.assert_allclose(back_position, position, atol=1e-12)
    np.testing.assert_allclose(back_quaternion, quaternion, atol=1e-12)


@pytest.mark.parametrize("convention", list(Convention))
def test_random_poses_round_trip_and_looking_up_stays_up(convention):
    rng = np.random.default_rng(3)
    for _ in range(20):
        quaternion = rng.normal(size=4)
        quaternion = (quaternion / np.linalg.norm(quaternion) * np.sign(quaternion[3])).tolist()
        position = rng.uniform(-5, 5, size=3).tolist()
        engine = from_project(convention, position, quaternion)
        again = to_project(convention, *engine)
        assert_poses_close(pose_matrix(*again), pose_matrix(position, quaternion), translation_m=1e-9,
                           rotation_deg=1e-4)
    # an engine camera looking straight up (the engine's y) looks along the project's +z
    up = {Convention.UNITY: [-S, 0, 0, S], Convention.OPENCV: None}.get(convention, [S, 0, 0, S])
    if up is not None:
        forward = pose_matrix(*to_project(convention, [0, 0, 0], up))[:3, 2]
        np.testing.assert_allclose(forward, [0, 0, 1], atol=1e-12)


def test_an_unknown_convention_is_refused_by_name():
    assert Convention.named(None) is Convention.OPENCV
    with pytest.raises(ConventionError, match="'unity'"):
        Convention.named("directx")
