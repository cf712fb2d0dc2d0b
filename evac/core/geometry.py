"""Geometry shared by every part: the similarity transform and its Umeyama fit, pinhole projection,
and the one conversion between floorplan grid cells and world coordinates.

Conventions: world = floorplan frame (metres, x right, y up, z up); poses are camera-to-world with
OpenCV camera axes; grid row 0 is the top of the image, ``origin`` the world position of the grid's
lower-left corner (ROS map_server).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from evac.core.camera import Camera
from evac.core.errors import AlignmentError

__all__ = ["Similarity", "umeyama", "rotation_between", "project", "cell_of", "world_to_cell",
           "cell_to_world", "cell_corner", "epipolar_inliers"]


@dataclass(kw_only=True)
class Similarity:
    """``x_target = scale * rotation @ x_source + translation`` (3D; a 2D fit rotates about z).

    Attributes:
        scale: uniform scale (1 for a rigid transform).
        rotation: (3, 3) rotation matrix.
        translation: (3,) translation in metres.
    """

    scale: float = 1.0
    rotation: np.ndarray
    translation: np.ndarray

    def apply_points(self, xyz: np.ndarray) -> np.ndarray:
        """Transform (n, 3) points."""
        return self.scale * np.asarray(xyz) @ self.rotation.T + self.translation

    def apply_poses(self, poses: np.ndarray) -> np.ndarray:
        """Transform (n, 4, 4) camera-to-source poses (rotation and centre; the scale stays out of R)."""
        out = np.array(poses, dtype=float, copy=True)
        out[:, :3, :3] = np.einsum("ij,njk->nik", self.rotation, out[:, :3, :3])
        out[:, :3, 3] = self.apply_points(out[:, :3, 3])
        return out

    def apply_pose(self, pose: np.ndarray) -> np.ndarray:
        """Transform one 4x4 camera-to-source pose."""
        return self.apply_poses(np.asarray(pose, dtype=float)[None])[0]

    def compose(self, other: Similarity) -> tuple[float, np.ndarray, np.ndarray]:
        """(scale, rotation, translation) of this transform followed by ``other``."""
        return (other.scale * self.scale, other.rotation @ self.rotation,
                other.scale * other.rotation @ self.translation + other.translation)

    @classmethod
    def identity(cls) -> Similarity:
        """The transform that changes nothing."""
        return cls(rotation=np.eye(3), translation=np.zeros(3))


def umeyama(source: np.ndarray, target: np.ndarray, *, weights: np.ndarray | None = None,
            with_scale: bool = True) -> Similarity:
    """(Weighted) least-squares similarity taking ``source`` onto ``target`` (Umeyama 1991).

    Arguments:
        source: (n, 2) or (n, 3) points; a 2D fit is returned as a rotation about z.
        target: corresponding points, same shape.
        weights: (n,) non-negative weights (default: equal).
        with_scale: estimate the scale; otherwise it is 1.

    Raises:
        AlignmentError: fewer than two points, or all source points coincide.
    """
    source, target = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    if len(source) < 2 or source.shape != target.shape or source.shape[1] not in (2, 3):
        raise AlignmentError("a similarity needs at least two corresponding 2D or 3D points")
    w = np.full(len(source), 1.0 / len(source)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mean_s, mean_t = w @ source, w @ target
    centred_s, centred_t = source - mean_s, target - mean_t
    u, singular, vt = np.linalg.svd((centred_t * w[:, None]).T @ centred_s)
    sign = np.eye(source.shape[1])
    sign[-1, -1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ sign @ vt
    variance = float(w @ (centred_s**2).sum(axis=1))
    if variance < 1e-12:
        raise AlignmentError("the points coincide; place them apart")
    scale = float(np.trace(np.diag(singular) @ sign) / variance) if with_scale else 1.0
    translation = mean_t - scale * rotation @ mean_s
    if source.shape[1] == 2:
        rotation3, translation3 = np.eye(3), np.zeros(3)
        rotation3[:2, :2], translation3[:2] = rotation, translation
        rotation, translation = rotation3, translation3
    return Similarity(scale=scale, rotation=rotation, translation=translation)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * skew + (1 - c) * skew @ skew


def project(camera: Camera, cam_from_world: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection (no distortion) of world points.

    Arguments:
        camera: intrinsics.
        cam_from_world: one (3, 4) or (4, 4) world-to-camera matrix, or one per point (n, 3|4, 4).
        xyz: (n, 3) world points.

    Returns:
        (pixels, depth): (n, 2) pixels and (n,) depths along the optical axis; points at or behind the
        camera (depth <= 0) project far outside any image.
    """
    cam_from_world = np.asarray(cam_from_world, dtype=float)
    if cam_from_world.ndim == 2:
        local = xyz @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    else:
        local = np.einsum("nij,nj->ni", cam_from_world[:, :3, :3], xyz) + cam_from_world[:, :3, 3]
    depth = local[:, 2]
    safe = np.where(depth > 1e-9, depth, 1e-9)
    pixels = np.column_stack([camera.fx * local[:, 0] / safe + camera.cx, camera.fy * local[:, 1] / safe + camera.cy])
    return pixels, depth


@numba.njit(cache=True, inline="always")
def cell_of(x: float, y: float, x0: float, y0: float, resolution: float, rows: int) -> tuple[int, int]:
    """(row, col) of the grid cell under one world point; a non-finite or huge point gives (-1, -1).

    Callable from Python and from numba code; the one scalar form of :func:`world_to_cell`.
    """
    along_x, along_y = (x - x0) / resolution, (y - y0) / resolution
    if not (abs(along_x) < 2.0**31 and abs(along_y) < 2.0**31):  # also False for nan
        return -1, -1
    col_f, row_f = math.floor(along_x), math.floor(along_y)
    return rows - 1 - int(row_f), int(col_f)


def world_to_cell(xy: np.ndarray, origin: tuple[float, float], resolution: float,
                  rows: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) integer arrays of the cells under world points (..., 2); may be out of bounds."""
    xy = np.asarray(xy, dtype=float)
    col = np.floor((xy[..., 0] - origin[0]) / resolution).astype(int)
    row = rows - 1 - np.floor((xy[..., 1] - origin[1]) / resolution).astype(int)
    return row, col


def cell_corner(row: np.ndarray, col: np.ndarray, origin: tuple[float, float], resolution: float,
                rows: int) -> np.ndarray:
    """World (x, y) of the lower-left corner of cells (row, col); fractional indices allowed."""
    x = origin[0] + np.asarray(col, dtype=float) * resolution
    y = origin[1] + (rows - 1 - np.asarray(row, dtype=float)) * resolution
    return np.stack([x, y], axis=-1)


def cell_to_world(row: np.ndarray, col: np.ndarray, origin: tuple[float, float], resolution: float,
                  rows: int) -> np.ndarray:
    """World (x, y) of cell centres, shape (..., 2)."""
    return cell_corner(np.asarray(row, dtype=float) - 0.5, np.asarray(col, dtype=float) + 0.5,
                       origin, resolution, rows)


def epipolar_inliers(points_a: np.ndarray, points_b: np.ndarray, *, threshold_px: float) -> np.ndarray:
    """(n,) bool: the matched pixels (n, 2) in two images consistent with one fundamental matrix
    (OpenCV RANSAC, ``threshold_px`` from the epipolar line, confidence 0.999); all False under 8 matches."""
    if len(points_a) < 8:
        return np.zeros(len(points_a), dtype=bool)
    _, mask = cv2.findFundamentalMat(points_a, points_b, cv2.FM_RANSAC, threshold_px, 0.999)
    return np.zeros(len(points_a), dtype=bool) if mask is None else mask.ravel() > 0
