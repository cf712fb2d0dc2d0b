"""Pinhole camera intrinsics with OpenCV distortion, stored as OpenCV FileStorage YAML.

The file holds ``image_width``, ``image_height``, ``camera_matrix`` (3x3) and
``distortion_coefficients`` (k1, k2, p1, p2[, k3]).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from evac.core.errors import EvacError


class CameraError(EvacError):
    """Intrinsics that cannot be read or make no sense."""


@dataclass(frozen=True, eq=False)
class Camera:
    """Pinhole intrinsics plus OpenCV distortion coefficients."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def __post_init__(self) -> None:
        values = np.array([self.width, self.height, self.fx, self.fy, self.cx, self.cy], dtype=float)
        if not np.isfinite(values).all() or (values[:4] <= 0).any():
            raise CameraError(f"invalid intrinsics: size {self.width}x{self.height}, "
                              f"fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}")
        if not np.isfinite(self.dist).all():
            raise CameraError("distortion coefficients must be finite")

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> "Camera":
        """A centred pinhole camera with square pixels and the given horizontal field of view."""
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)


def read_camera(path: str | Path) -> Camera:
    """Read intrinsics from an OpenCV FileStorage YAML file."""
    path = Path(path)
    if not path.is_file():
        raise CameraError(f"camera file not found: {path}")
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not storage.isOpened():
            raise CameraError(f"{path}: not an OpenCV FileStorage file")
        matrix = storage.getNode("camera_matrix").mat()
        dist_node = storage.getNode("distortion_coefficients")
        dist = np.zeros(4) if dist_node.empty() else dist_node.mat()
        width, height = storage.getNode("image_width").real(), storage.getNode("image_height").real()
    except cv2.error as err:
        raise CameraError(f"{path}: cannot parse ({err.msg.strip()})") from None
    finally:
        storage.release()
    if matrix is None or matrix.shape != (3, 3):
        raise CameraError(f"{path}: camera_matrix must be a 3x3 matrix")
    if dist is None:
        raise CameraError(f"{path}: distortion_coefficients must be a matrix")
    return Camera(width=int(width), height=int(height), fx=float(matrix[0, 0]), fy=float(matrix[1, 1]),
                  cx=float(matrix[0, 2]), cy=float(matrix[1, 2]), dist=np.asarray(dist, dtype=float).ravel())


def write_camera(path: str | Path, camera: Camera) -> Path:
    """Write intrinsics as OpenCV FileStorage YAML."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", int(camera.width))
    storage.write("image_height", int(camera.height))
    storage.write("camera_matrix", camera.K)
    storage.write("distortion_coefficients", np.asarray(camera.dist, dtype=float).reshape(1, -1))
    storage.release()
    return path
