"""Pinhole camera intrinsics with OpenCV distortion, stored as OpenCV FileStorage YAML.

The file holds ``image_width``, ``image_height``, ``camera_matrix`` (3x3) and
``distortion_coefficients`` (k1, k2, p1, p2[, k3]). :func:`read_camera` also reads the two other
formats recordings come with: ROS ``camera_info`` YAML (``camera_matrix: {rows, cols, data}``, or a
``sensor_msgs/CameraInfo`` dump with ``K``/``D``) and plain YAML (``width``, ``height`` and ``fx``, ``fy``,
``cx``, ``cy`` or ``K: [9 numbers]``, optional ``dist``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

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


FORMATS = ("OpenCV FileStorage (%YAML:1.0 with camera_matrix, distortion_coefficients, image_width, image_height), "
           "ROS camera_info YAML (image_width, image_height, camera_matrix.data, distortion_coefficients.data) or "
           "plain YAML (width, height and fx, fy, cx, cy or K: [9 numbers]; optional dist)")
"""The intrinsics files :func:`read_camera` takes, as error messages name them."""


def read_camera(path: str | Path) -> Camera:
    """Read intrinsics from an OpenCV FileStorage, ROS ``camera_info`` or plain YAML file.

    Raises:
        CameraError: missing file, or a file in none of the :data:`FORMATS`, naming them.
    """
    path = Path(path)
    if not path.is_file():
        raise CameraError(f"camera file not found: {path}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise CameraError(f"cannot read camera file {path}: {err}") from None
    if text.lstrip().startswith("%YAML") or "opencv-matrix" in text or path.suffix.lower() in (".xml", ".json"):
        return _read_file_storage(path)
    try:
        spec = yaml.safe_load(text)
    except yaml.YAMLError:
        spec = None
    if not isinstance(spec, dict):
        raise CameraError(f"{path}: not an intrinsics file; expected {FORMATS}")
    try:
        return _camera_from_mapping(spec)
    except (KeyError, TypeError, ValueError) as err:
        raise CameraError(f"{path}: cannot read intrinsics ({err}); expected {FORMATS}") from None


def _camera_from_mapping(spec: dict) -> Camera:
    """Intrinsics from a ROS camera_info or plain mapping (KeyError/TypeError/ValueError when incomplete)."""
    lower = {str(k).lower(): v for k, v in spec.items()}
    width = lower.get("image_width", lower.get("width"))
    height = lower.get("image_height", lower.get("height"))
    if width is None or height is None:
        raise KeyError("image size: give width and height (or image_width and image_height)")
    matrix = lower.get("camera_matrix", lower.get("k"))
    if isinstance(matrix, dict):  # ROS camera_info: {rows, cols, data}
        matrix = matrix["data"]
    if matrix is not None:
        K = np.asarray(matrix, dtype=float).reshape(3, 3)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    else:
        fx, fy, cx, cy = (float(lower[k]) for k in ("fx", "fy", "cx", "cy"))
    dist = lower.get("distortion_coefficients", lower.get("dist", lower.get("d", [])))
    if isinstance(dist, dict):
        dist = dist["data"]
    dist = np.asarray(dist if dist is not None else [], dtype=float).ravel()
    return Camera(width=int(width), height=int(height), fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy),
                  dist=dist if dist.size else np.zeros(4))


def _read_file_storage(path: Path) -> Camera:
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not storage.isOpened():
            raise CameraError(f"{path}: not an OpenCV FileStorage file; expected {FORMATS}")
        matrix = storage.getNode("camera_matrix").mat()
        dist_node = storage.getNode("distortion_coefficients")
        dist = np.zeros(4) if dist_node.empty() else dist_node.mat()
        width, height = storage.getNode("image_width").real(), storage.getNode("image_height").real()
    except cv2.error as err:
        raise CameraError(f"{path}: cannot parse ({err.msg.strip()}); expected {FORMATS}") from None
    finally:
        storage.release()
    if matrix is None or matrix.shape != (3, 3):
        raise CameraError(f"{path}: camera_matrix must be a 3x3 matrix; expected {FORMATS}")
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
