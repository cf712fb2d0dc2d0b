"""Camera trajectories in TUM format: ``timestamp tx ty tz qx qy qz qw`` per line.

Poses are camera-to-world 4x4 matrices with OpenCV camera axes (x right,
y down, z forward); the world is the floorplan frame (metres, z up).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from evac.core.errors import EvacError


class TrajectoryError(EvacError):
    """A trajectory file that cannot be read."""


@dataclass
class Trajectory:
    """Timestamped camera-to-world poses.

    Attributes:
        timestamps: (n,) seconds.
        poses: (n, 4, 4) camera-to-world matrices.
    """

    timestamps: np.ndarray
    poses: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) camera centres in the world frame."""
        return self.poses[:, :3, 3]

    def at(self, timestamps: np.ndarray, *, tolerance: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Poses whose timestamps match the given ones within ``tolerance``.

        Returns:
            (found, poses): ``found`` (m,) bool per asked timestamp, ``poses`` (m, 4, 4)
            with identity where not found.
        """
        asked = np.asarray(timestamps, dtype=float)
        index = np.clip(np.searchsorted(self.timestamps, asked), 1, max(len(self) - 1, 1))
        before = np.clip(index - 1, 0, len(self) - 1)
        index = np.clip(index, 0, len(self) - 1)
        nearest = np.where(np.abs(self.timestamps[before] - asked) <= np.abs(self.timestamps[index] - asked),
                           before, index)
        found = np.abs(self.timestamps[nearest] - asked) <= tolerance
        poses = np.where(found[:, None, None], self.poses[nearest], np.eye(4))
        return found, poses


def pose_matrix(position: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """4x4 pose from a position and a quaternion (x, y, z, w)."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quaternion_xyzw).as_matrix()
    pose[:3, 3] = position
    return pose


def quaternion_xyzw(pose: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a 4x4 pose's rotation, with w >= 0."""
    q = Rotation.from_matrix(pose[:3, :3]).as_quat()
    return q if q[3] >= 0 else -q


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory; ``#`` lines are comments. Rows are sorted by time."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError(f"trajectory file not found: {path}")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise TrajectoryError(f"{path}:{number}: not a number in {line!r}") from None
        if len(values) != 8 or not np.isfinite(values).all():
            raise TrajectoryError(f"{path}:{number}: expected 8 finite numbers "
                                  "(timestamp tx ty tz qx qy qz qw)")
        if abs(np.linalg.norm(values[4:]) - 1.0) > 1e-3:
            raise TrajectoryError(f"{path}:{number}: quaternion is not of unit length")
        rows.append(values)
    if not rows:
        raise TrajectoryError(f"{path}: no poses in the file")
    data = np.array(rows)[np.argsort([r[0] for r in rows], kind="stable")]
    poses = np.stack([pose_matrix(r[1:4], r[4:8]) for r in data])
    return Trajectory(timestamps=data[:, 0], poses=poses)


def write_tum(path: str | Path, trajectory: Trajectory) -> Path:
    """Write a trajectory in TUM format (one pose per line)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw (camera-to-world, OpenCV camera axes)"]
    for stamp, pose in zip(trajectory.timestamps, trajectory.poses):
        t, q = pose[:3, 3], quaternion_xyzw(pose)
        lines.append(f"{stamp:.6f} " + " ".join(f"{v:.6f}" for v in (*t, *q)))
    path.write_text("\n".join(lines) + "\n")
    return path


def pose_errors(estimated: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-centre distance (m) and rotation angle (deg) between pose stacks (n, 4, 4)."""
    translation = np.linalg.norm(estimated[:, :3, 3] - truth[:, :3, 3], axis=1)
    relative = np.einsum("nji,njk->nik", estimated[:, :3, :3], truth[:, :3, :3])
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return translation, np.degrees(np.arccos(cos))
