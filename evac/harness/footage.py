"""Recorded walks for replay: frames (as the encoded files), ground-truth and device poses, intrinsics."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from evac.core.camera import Camera, read_camera
from evac.core.errors import EvacError
from evac.core.trajectory import Trajectory, read_tum
from evac.mapping.frames import Footage, open_footage

JPEG_QUALITY = 90


class RecordingError(EvacError):
    """A footage directory that cannot be replayed."""


@dataclass(frozen=True)
class Recording:
    """One walk from ``evac synth`` (``frames/`` or ``video.mp4``, ``groundtruth.txt``, ``camera.yaml``,
    optional ``device_poses.txt``).

    Attributes:
        path: the directory.
        camera: intrinsics.
        groundtruth: camera-to-floorplan poses (what a device tracking in the floorplan frame reports).
        device: the walk in the device's own frame (None when absent).
        footage: the frames, None for a poses-only replay.
    """

    path: Path
    camera: Camera
    groundtruth: Trajectory
    device: Trajectory | None
    footage: Footage | None

    @property
    def timestamps(self) -> np.ndarray:
        """Times of the replayed samples: the frames', else the ground truth's."""
        return self.footage.timestamps if self.footage is not None else self.groundtruth.timestamps

    @property
    def duration_s(self) -> float:
        """Length of the walk."""
        return float(self.timestamps[-1] - self.timestamps[0]) if len(self.timestamps) > 1 else 0.0

    def index_at(self, t: float) -> int:
        """Sample shown ``t`` seconds into the walk (wrapping around at its end)."""
        stamps = self.timestamps
        local = stamps[0] + (t % self.duration_s if self.duration_s > 0 else 0.0)
        return int(np.clip(np.searchsorted(stamps, local, side="right") - 1, 0, len(stamps) - 1))

    def image_bytes(self, index: int) -> bytes:
        """The frame as the device would upload it: the recorded file's bytes (JPEG-encoded from a video)."""
        if self.footage.images:
            return self.footage.images[index].read_bytes()
        _, _, grey = next(self.footage.frames(start=index))
        ok, data = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        return data.tobytes()

    def poses_at(self, index: int) -> tuple[float, np.ndarray, np.ndarray | None]:
        """``(timestamp, floorplan pose, device pose or None)`` of sample ``index``."""
        stamp = float(self.timestamps[index])
        found, pose = self.groundtruth.at(np.array([stamp]), tolerance=0.02)
        if not found[0]:
            raise RecordingError(f"{self.path}: no ground-truth pose at t={stamp:.3f}")
        device = None
        if self.device is not None:
            seen, device_pose = self.device.at(np.array([stamp]), tolerance=0.02)
            device = device_pose[0] if seen[0] else None
        return stamp, pose[0], device


def frames_with_groundtruth_times(footage: Footage, truth: Trajectory) -> Footage:
    """The frames timed by the ground truth when there is one pose per frame (as ``evac synth`` writes)."""
    if len(footage) == len(truth):
        return Footage(path=footage.path, timestamps=truth.timestamps, images=footage.images)
    return footage


def load_recording(path: str | Path, *, with_frames: bool) -> Recording:
    """Index a footage directory (images are read when sent).

    Arguments:
        path: output directory of ``evac synth``.
        with_frames: the replay sends frames (else only poses are needed).
    """
    path = Path(path)
    if not (path / "groundtruth.txt").is_file():
        raise RecordingError(f"{path}: not a footage directory (no groundtruth.txt)")
    footage = None
    if with_frames:
        source = path / "frames" if (path / "frames").is_dir() else path / "video.mp4"
        if not source.exists():
            raise RecordingError(f"{path}: neither frames/ nor video.mp4 to replay")
        footage = frames_with_groundtruth_times(open_footage(source), read_tum(path / "groundtruth.txt"))
    device = read_tum(path / "device_poses.txt") if (path / "device_poses.txt").is_file() else None
    return Recording(path=path, camera=read_camera(path / "camera.yaml"), groundtruth=read_tum(path / "groundtruth.txt"),
                     device=device, footage=footage)


def write_y4m(recording: Recording, out: str | Path, *, fps: int) -> Path:
    """The recording's frames as a YUV4MPEG2 (4:2:0) video at ``fps``: a camera for Chromium's
    ``--use-file-for-fake-video-capture``."""
    if recording.footage is None or not recording.footage.images:
        raise RecordingError(f"{recording.path}: no frame files to write as video")
    out = Path(out)
    first = cv2.imread(str(recording.footage.images[0]), cv2.IMREAD_COLOR)
    height, width = first.shape[:2]
    with out.open("wb") as video:
        video.write(f"YUV4MPEG2 W{width} H{height} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        for image in recording.footage.images:
            frame = cv2.imread(str(image), cv2.IMREAD_COLOR)
            video.write(b"FRAME\n" + cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420).tobytes())
    return out
