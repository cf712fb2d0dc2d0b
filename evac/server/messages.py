"""Parsing what devices send (HTTP form/JSON or msgpack over the WebSocket) into checked records."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from evac.core.conventions import Convention, ConventionError
from evac.server.errors import InvalidInput
from evac.server.localization import Intrinsics, Prior
from evac.server.poses import Pose, pose_from_api


class PoseFrame(enum.Enum):
    """The frame a reported pose is expressed in."""

    FLOORPLAN = "floorplan"
    DEVICE = "device"


@dataclass(frozen=True)
class PoseReport:
    """A pose tracked on the device: camera-to-world in ``frame`` at device time ``timestamp``."""

    timestamp: float
    pose: Pose
    frame: PoseFrame


@dataclass(frozen=True)
class FrameUpload:
    """A camera frame: encoded image, intrinsics, device time, the device's own pose if it tracks one, and
    its prior (the last pose reply it got) if it sends one."""

    image: bytes
    intrinsics: Intrinsics
    timestamp: float
    device_pose: np.ndarray | None = None
    convention: Convention = Convention.OPENCV
    prior: Prior | None = None


def required(data: Mapping[str, Any], key: str) -> Any:
    """``data[key]``; InvalidInput naming the key when it is absent."""
    if key not in data or data[key] is None:
        raise InvalidInput(f"missing field {key!r}")
    return data[key]


def finite_number(value: Any, *, what: str) -> float:
    """A finite float; InvalidInput otherwise."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InvalidInput(f"{what} must be finite, got {value!r}")
    return number


def number_list(value: Any, *, what: str) -> list[float]:
    """A list of numbers given as a sequence or a comma-separated string."""
    if isinstance(value, str):
        value = [v for v in value.replace(" ", "").split(",") if v]
    if not isinstance(value, (list, tuple)):
        raise InvalidInput(f"{what} must be a list of numbers or a comma-separated string")
    return [finite_number(v, what=what) for v in value]


def parse_convention(data: Mapping[str, Any]) -> Convention:
    """The message's pose ``convention`` (default ``opencv``); InvalidInput for an unknown one."""
    try:
        return Convention.named(data.get("convention"))
    except ConventionError as err:
        raise InvalidInput(str(err)) from None


def parse_pose_report(data: Mapping[str, Any]) -> PoseReport:
    """A pose report from ``{"timestamp", "position", "orientation", "frame"[, "convention"]}``, converted to
    the project's axes; InvalidInput when malformed."""
    frame_name = data.get("frame") or PoseFrame.FLOORPLAN.value
    try:
        frame = PoseFrame(frame_name)
    except ValueError:
        raise InvalidInput(f"frame must be 'floorplan' or 'device', got {frame_name!r}") from None
    pose = pose_from_api(required(data, "position"), required(data, "orientation"), parse_convention(data))
    return PoseReport(timestamp=finite_number(required(data, "timestamp"), what="timestamp"), pose=pose,
                      frame=frame)


def parse_intrinsics(data: Mapping[str, Any]) -> Intrinsics:
    """``fx, fy, cx, cy`` (positive focal lengths) and optional ``dist``; InvalidInput when malformed."""
    fx, fy, cx, cy = (finite_number(required(data, key), what=key) for key in ("fx", "fy", "cx", "cy"))
    if fx <= 0 or fy <= 0:
        raise InvalidInput(f"focal lengths must be positive, got fx={fx}, fy={fy}")
    dist = tuple(number_list(data["dist"], what="dist")) if data.get("dist") not in (None, "") else ()
    if len(dist) not in (0, 4, 5, 8):
        raise InvalidInput(f"dist must hold 4, 5 or 8 OpenCV coefficients, got {len(dist)}")
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, dist=dist)


def parse_device_pose(value: Any, convention: Convention, *, what: str = "device_pose") -> np.ndarray | None:
    """Optional pose of a frame: 7 numbers ``tx, ty, tz, qx, qy, qz, qw`` (list or string) in ``convention``,
    as a 4x4 in the project's axes."""
    if value in (None, ""):
        return None
    numbers = number_list(value, what=what)
    if len(numbers) != 7:
        raise InvalidInput(f"{what} must be 7 numbers tx,ty,tz,qx,qy,qz,qw, got {len(numbers)}")
    return pose_from_api(numbers[:3], numbers[3:], convention).matrix


def parse_prior(data: Mapping[str, Any], convention: Convention) -> Prior | None:
    """Optional prior of a frame: ``prior_pose`` (the last reply's floorplan pose as the reply gave it, 7
    numbers), ``prior_ts`` (its device timestamp) and ``prior_device_pose`` (the device's own pose then, in
    ``convention`` like ``device_pose``). A worker uses it only when ``prior_ts`` is at most
    :data:`evac.server.backends.MAX_TRACKING_GAP_S` before the frame's timestamp."""
    pose = parse_device_pose(data.get("prior_pose"), Convention.OPENCV, what="prior_pose")
    if pose is None:
        if data.get("prior_device_pose") not in (None, "") or data.get("prior_ts") not in (None, ""):
            raise InvalidInput("prior_ts and prior_device_pose need prior_pose")
        return None
    return Prior(pose=pose, timestamp=finite_number(required(data, "prior_ts"), what="prior_ts"),
                 device_pose=parse_device_pose(data.get("prior_device_pose"), convention,
                                                       what="prior_device_pose"))


def parse_frame_upload(data: Mapping[str, Any], image: bytes) -> FrameUpload:
    """A frame upload from its fields and the encoded image bytes; InvalidInput when a field is malformed."""
    convention = parse_convention(data)
    return FrameUpload(image=image, intrinsics=parse_intrinsics(data),
                       timestamp=finite_number(required(data, "timestamp"), what="timestamp"),
                       device_pose=parse_device_pose(data.get("device_pose"), convention), convention=convention,
                       prior=parse_prior(data, convention))
