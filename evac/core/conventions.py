"""Device pose conventions: the axes in which AR engines report camera poses, and their conversion to the
project's (world z up; OpenCV camera axes x right, y down, z forward).

A device reports a camera-to-world pose in its engine's axes. Conversion is ``R = W R_dev C`` and
``t = W t_dev``: ``W`` takes the engine's world axes to the project's world axes (metres kept), ``C``
takes OpenCV camera axes to the engine's camera axes. Engines with y up map their horizontal plane
onto the floor: the engine's x stays x and its "forward" horizontal axis becomes the project's y.

- ``opencv``: the project's own axes (identity).
- ``unity``: left-handed, y up, the camera looks along +z (x right, y up): world (x, y, z) -> (x, z, y).
- ``arkit``, ``arcore``, ``openxr``: right-handed, y up, the camera looks along -z (x right, y up):
  world (x, y, z) -> (x, -z, y).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from evac.core.errors import EvacError


class ConventionError(EvacError):
    """A pose convention the project does not know."""


class Convention(enum.Enum):
    """The pose conventions a device may report in."""

    OPENCV = "opencv"
    UNITY = "unity"
    ARKIT = "arkit"
    ARCORE = "arcore"
    OPENXR = "openxr"

    @classmethod
    def named(cls, name: str | None) -> Convention:
        """The convention called ``name`` (None: ``opencv``); ConventionError for an unknown name."""
        try:
            return cls(name or cls.OPENCV.value)
        except ValueError:
            known = ", ".join(repr(c.value) for c in cls)
            raise ConventionError(f"convention must be one of {known}, got {name!r}") from None


Y_UP_RIGHT_HANDED = (np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.diag([1.0, -1.0, -1.0]))
AXES: dict[Convention, tuple[np.ndarray, np.ndarray]] = {
    Convention.OPENCV: (np.eye(3), np.eye(3)),
    Convention.UNITY: (np.array([[1.0, 0, 0], [0, 0, 1], [0, 1, 0]]), np.diag([1.0, -1.0, 1.0])),
    Convention.ARKIT: Y_UP_RIGHT_HANDED,
    Convention.ARCORE: Y_UP_RIGHT_HANDED,
    Convention.OPENXR: Y_UP_RIGHT_HANDED,
}
"""Per convention ``(W, C)``: engine world axes -> project world axes, OpenCV camera axes -> engine camera axes."""


def quaternion_xyzw_of(rotation: np.ndarray) -> list[float]:
    """Unit quaternion ``[x, y, z, w]`` (w >= 0) of a 3x3 rotation."""
    quaternion = Rotation.from_matrix(rotation).as_quat()
    return [float(v) for v in (quaternion if quaternion[3] >= 0 else -quaternion)]


def engine_rotation(quaternion: Sequence[float]) -> np.ndarray:
    """The 3x3 matrix of a quaternion ``[x, y, z, w]`` in the engine's own axes (same algebra in either
    handedness: the matrix then acts on that engine's coordinates)."""
    return Rotation.from_quat(np.asarray(quaternion, dtype=float)).as_matrix()


def to_project(convention: Convention, position: Sequence[float],
               quaternion: Sequence[float]) -> tuple[list[float], list[float]]:
    """A camera-to-world pose ``(position, [qx, qy, qz, qw])`` reported in ``convention``, in project axes."""
    if convention is Convention.OPENCV:
        return list(position), list(quaternion)
    world, camera = AXES[convention]
    rotation = world @ engine_rotation(quaternion) @ camera
    return [float(v) for v in world @ np.asarray(position, dtype=float)], quaternion_xyzw_of(rotation)


def from_project(convention: Convention, position: Sequence[float],
                 quaternion: Sequence[float]) -> tuple[list[float], list[float]]:
    """The inverse of :func:`to_project`: a project-axes pose as ``convention`` would report it."""
    if convention is Convention.OPENCV:
        return list(position), list(quaternion)
    world, camera = AXES[convention]
    rotation = world.T @ engine_rotation(quaternion) @ camera.T  # proper: W and C flip handedness together
    return [float(v) for v in world.T @ np.asarray(position, dtype=float)], quaternion_xyzw_of(rotation)


def world_axes(convention: Convention) -> np.ndarray:
    """``W``: the 3x3 matrix taking the convention's world coordinates to the project's."""
    return AXES[convention][0]
