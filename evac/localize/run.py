"""Localize every frame of a footage, frame by frame (relocalize) or as a stream (track)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import Enum

import numpy as np

from evac.core.camera import Camera
from evac.core.progress import progress_bar
from evac.core.trajectory import Trajectory
from evac.localize.localizer import Localizer
from evac.localize.tracker import Tracker
from evac.mapping.frames import Footage


class LocalizeMode(Enum):
    """How frames are treated."""

    RELOCALIZE = "relocalize"  # every frame on its own
    TRACK = "track"  # one device's stream: motion model, local map, relocalization when lost


@dataclass
class FootageRun:
    """What localizing a footage produced.

    Attributes:
        trajectory: camera-to-world poses of the localized frames (footage timestamps).
        ms_per_frame: (frames,) processing time per frame, failed ones included.
        frames: number of frames in the footage.
        timestamps: (frames,) every frame's timestamp.
        stages: (frames,) how far each frame got (:class:`evac.localize.localizer.Stage` values).
        candidates: per frame, the keyframes relocalization tried (empty for tracked frames).
        odometry: (frames,) True where the pose came from the device's odometry (tracking with device poses).
    """

    trajectory: Trajectory
    ms_per_frame: np.ndarray
    frames: int
    timestamps: np.ndarray
    stages: np.ndarray
    candidates: list[np.ndarray]
    odometry: np.ndarray


def localize_footage(localizer: Localizer, footage: Footage, camera: Camera, *,
                     mode: LocalizeMode = LocalizeMode.RELOCALIZE, device_poses: Trajectory | None = None,
                     progress: bool = True) -> FootageRun:
    """Localize each frame; time only the localization (not the decoding).

    Arguments:
        localizer: the map's localizer.
        footage: the frames.
        camera: their intrinsics.
        mode: relocalize every frame, or track the stream.
        device_poses: when tracking, the device's own poses of the frames (its visual-inertial odometry), by
            timestamp: its motion predicts each frame, and places frames nothing else does
            (:class:`evac.localize.tracker.Tracker`).
        progress: a progress bar on stderr (drawn only on a terminal, see :mod:`evac.core.progress`).

    Returns:
        The localized trajectory and the per-frame timings.
    """
    tracker = Tracker(localizer) if mode is LocalizeMode.TRACK else None
    stamps, poses, times, previous = [], [], [], None
    every, stages, candidates, odometry = [], [], [], []
    for _, stamp, image in progress_bar(footage.frames(), show=progress, total=len(footage),
                                        desc=f"localize ({mode.value})", unit="frame"):
        start = time.perf_counter()
        if tracker is not None:
            result = tracker.track(image, camera, dt_s=None if previous is None else stamp - previous,
                                   device_pose=device_pose_at(device_poses, stamp))
        else:
            result = localizer.localize(image, camera)
        previous = stamp
        times.append(1000.0 * (time.perf_counter() - start))
        every.append(stamp)
        stages.append(int(result.stage))
        candidates.append(result.candidates)
        odometry.append(result.odometry)
        if result.success:
            stamps.append(stamp)
            poses.append(result.pose)
    trajectory = Trajectory(timestamps=np.asarray(stamps, dtype=float),
                            poses=np.stack(poses) if poses else np.zeros((0, 4, 4)))
    return FootageRun(trajectory=trajectory, ms_per_frame=np.asarray(times), frames=len(footage),
                      timestamps=np.asarray(every, dtype=float), stages=np.asarray(stages, dtype=int),
                      candidates=candidates, odometry=np.asarray(odometry, dtype=bool))


def device_pose_at(device_poses: Trajectory | None, stamp: float, *, tolerance_s: float = 1e-3) -> np.ndarray | None:
    """The device's own pose of the frame at ``stamp`` (None without device poses or one at that time)."""
    if device_poses is None:
        return None
    found, poses = device_poses.at(np.array([stamp]), tolerance=tolerance_s)
    return poses[0] if found[0] else None
