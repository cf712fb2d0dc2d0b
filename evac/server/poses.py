"""Camera poses as the API carries them: position + quaternion in, 4x4 inside, heading on the floor out."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from evac.core.conventions import Convention, quaternion_xyzw_of, to_project, world_axes
from evac.core.geometry import Similarity
from evac.core.trajectory import quaternion_xyzw
from evac.server.errors import InvalidInput

QUATERNION_NORM_TOLERANCE = 0.05
"""A quaternion whose norm is further than this from 1 is refused rather than silently normalised."""


def finite_vector(values: Sequence[float], *, length: int, what: str) -> list[float]:
    """``values`` as ``length`` finite floats; InvalidInput otherwise (plain Python: this runs per report)."""
    try:
        numbers = [float(v) for v in values]
    except (TypeError, ValueError):
        raise InvalidInput(f"{what} must be {length} numbers") from None
    if len(numbers) != length:
        raise InvalidInput(f"{what} must be {length} numbers, got {len(numbers)}")
    if not all(map(math.isfinite, numbers)):
        raise InvalidInput(f"{what} must be finite, got {numbers}")
    return numbers


def quaternion_matrix(x: float, y: float, z: float, w: float) -> list[list[float]]:
    """Rotation matrix of a unit quaternion (x, y, z, w), closed form."""
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


@dataclass(frozen=True)
class Pose:
    """A camera-to-world pose as position and unit quaternion; the 4x4 matrix is built only when asked for
    (a pose report needs none: position, heading and the reply come from these numbers).

    Attributes:
        position: (x, y, z) world metres.
        quaternion: (x, y, z, w) of its rotation, w >= 0.
    """

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> "Pose":
        """Wrap a 4x4 pose (e.g. from the localizer)."""
        return cls(position=tuple(float(v) for v in matrix[:3, 3]),
                   quaternion=tuple(float(v) for v in quaternion_xyzw(matrix)))

    @cached_property
    def matrix(self) -> np.ndarray:
        """4x4 camera-to-world."""
        (r0, r1, r2), (x, y, z) = quaternion_matrix(*self.quaternion), self.position
        return np.array([[*r0, x], [*r1, y], [*r2, z], [0.0, 0.0, 0.0, 1.0]])

    @property
    def xy(self) -> tuple[float, float]:
        """Position on the floor."""
        return self.position[0], self.position[1]


def pose_from_api(position: Sequence[float], orientation: Sequence[float],
                  convention: Convention = Convention.OPENCV) -> Pose:
    """Camera-to-world pose from ``[x, y, z]`` and ``[qx, qy, qz, qw]`` reported in ``convention``, in the
    project's axes.

    Raises InvalidInput for non-finite values or a quaternion far from unit length.
    """
    xyz = finite_vector(position, length=3, what="position")
    quaternion = finite_vector(orientation, length=4, what="orientation")
    norm = math.sqrt(sum(v * v for v in quaternion))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise InvalidInput(f"orientation must be a unit quaternion [qx, qy, qz, qw], norm is {norm:.3f}")
    x, y, z, w = (v / norm for v in quaternion)
    if convention is not Convention.OPENCV:
        xyz, (x, y, z, w) = to_project(convention, xyz, (x, y, z, w))
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return Pose(position=(xyz[0], xyz[1], xyz[2]), quaternion=(x, y, z, w))


def heading_deg(pose: Pose) -> float:
    """Direction the camera looks, projected on the floor: degrees counter-clockwise from +x, in [0, 360).

    The camera's z axis is the third column of its rotation matrix, written out from the quaternion.
    """
    x, y, z, w = pose.quaternion
    return math.degrees(math.atan2(2 * (y * z - x * w), 2 * (x * z + y * w))) % 360.0


def pose_to_api(pose: Pose) -> dict:
    """The reply's ``pose`` object: position, orientation (x, y, z, w) and heading on the floor."""
    return {
        "position": [round(v, 4) for v in pose.position],
        "orientation": [round(v, 6) for v in pose.quaternion],
        "heading_deg": round(heading_deg(pose), 2),
    }


def alignment_to_api(transform: Similarity, *, convention: Convention, residual_m: float, pairs: int,
                     age_s: float) -> dict:
    """The reply's ``alignment``: device frame -> floorplan frame.

    ``rotation`` (quaternion x, y, z, w), ``translation`` (m) and ``scale`` act on device positions in the
    project's axes (``floor = scale * R @ p + t``); ``matrix`` (4x4, row-major) acts on positions in the
    device's own ``convention`` axes, so an AR app can place floorplan points in its world with its inverse.
    """
    matrix = np.eye(4)
    matrix[:3, :3] = transform.scale * transform.rotation @ world_axes(convention)
    matrix[:3, 3] = transform.translation
    return {"rotation": [round(v, 6) for v in quaternion_xyzw_of(transform.rotation)],
            "translation": [round(float(v), 4) for v in transform.translation],
            "scale": round(float(transform.scale), 6), "convention": convention.value,
            "matrix": np.round(matrix, 6).tolist(), "residual_m": round(residual_m, 4), "pairs": pairs,
            "age_s": round(age_s, 2)}
