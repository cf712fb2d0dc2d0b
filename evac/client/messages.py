"""What a device sends: frame and pose messages built from the project's camera and pose types."""

from __future__ import annotations

import numpy as np

from evac.core.camera import Camera
from evac.core.conventions import Convention
from evac.core.protocol import MessageType
from evac.core.trajectory import quaternion_xyzw


def pose_fields(pose: np.ndarray) -> tuple[list[float], list[float]]:
    """``[x, y, z]`` and ``[qx, qy, qz, qw]`` of a 4x4 camera-to-world pose."""
    return [float(v) for v in pose[:3, 3]], [float(v) for v in quaternion_xyzw(pose)]


def frame_message(image: bytes, camera: Camera, *, timestamp: float, device_pose: np.ndarray | None = None,
                  convention: Convention = Convention.OPENCV) -> dict:
    """A ``frame`` message: the encoded JPEG/PNG, its intrinsics, its device time and, for a device that
    tracks itself, its own 4x4 camera-to-device pose of the frame (in ``convention``'s axes)."""
    message = {"type": MessageType.FRAME.value, "image": image, "fx": float(camera.fx), "fy": float(camera.fy),
               "cx": float(camera.cx), "cy": float(camera.cy), "timestamp": float(timestamp)}
    if camera.has_distortion:
        message["dist"] = [float(v) for v in camera.dist]
    if device_pose is not None:
        position, orientation = pose_fields(device_pose)
        message["device_pose"] = position + orientation
        message["convention"] = convention.value
    return message


def pose_message(pose: np.ndarray, *, timestamp: float, frame: str = "floorplan",
                 convention: Convention = Convention.OPENCV) -> dict:
    """A ``pose`` message: a 4x4 camera-to-world pose tracked on the device, in the ``floorplan`` frame or the
    device's own (``device``, once its frames aligned it), in ``convention``'s axes."""
    position, orientation = pose_fields(pose)
    return {"type": MessageType.POSE.value, "timestamp": float(timestamp), "position": position,
            "orientation": orientation, "frame": frame, "convention": convention.value}
