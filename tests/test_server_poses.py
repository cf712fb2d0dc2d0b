"""Poses as the API carries them: the matrix built from position and quaternion, heading on the floor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.server.errors import InvalidInput
from evac.server.poses import Pose, heading_deg, pose_from_api, pose_to_api


@pytest.mark.parametrize("seed", range(20))
def test_matrix_and_heading_agree_with_the_rotation(seed):
    quaternion = Rotation.random(random_state=seed).as_quat()
    pose = pose_from_api([1.0, -2.0, 1.6], quaternion)
    np.testing.assert_allclose(pose.matrix[:3, :3], Rotation.from_quat(quaternion).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(pose.matrix[:3, 3], [1.0, -2.0, 1.6])
    forward = pose.matrix[:3, 2]
    assert heading_deg(pose) == pytest.approx(math.degrees(math.atan2(forward[1], forward[0])) % 360.0, abs=1e-9)
    again = Pose.from_matrix(pose.matrix)
    np.testing.assert_allclose(again.matrix, pose.matrix, atol=1e-12)
    assert again.quaternion[3] >= 0 and pose.quaternion[3] >= 0


def test_a_camera_looking_north_has_heading_90_and_replies_round():
    # OpenCV camera: z forward. Rotating +z onto world +y (north): columns x=(1,0,0), y=(0,0,-1), z=(0,1,0).
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    pose = pose_from_api([3.123456, 4.0, 1.5], Rotation.from_matrix(rotation).as_quat())
    assert heading_deg(pose) == pytest.approx(90.0)
    api = pose_to_api(pose)
    assert api["position"] == [3.1235, 4.0, 1.5] and api["heading_deg"] == 90.0
    assert pose.xy == (3.123456, 4.0)


def test_non_unit_quaternions_are_refused():
    with pytest.raises(InvalidInput, match="unit quaternion"):
        pose_from_api([0, 0, 0], [0, 0, 0, 2])
