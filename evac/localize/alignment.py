"""Device-frame alignment: the transform from a pose-only device's private frame to the floorplan.

Headsets with their own tracking (HoloLens, ARKit, ARCore) report camera poses in a frame of their
own. Whenever the localizer places one of their frames on the floorplan we get a pose pair; a robust
Umeyama fit over the recent pairs gives ``floor_from_device``, which then maps every pose-only report.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from evac.core.errors import AlignmentError
from evac.core.geometry import Similarity, umeyama


def orientation_alignment(device_rotations: np.ndarray, floor_rotations: np.ndarray, device_points: np.ndarray,
                          floor_points: np.ndarray) -> Similarity:
    """Rigid transform from the camera orientations (chordal mean of ``R_floor R_device^T``).

    Used when the positions are (nearly) collinear, e.g. a device walking down a straight corridor,
    where the rotation about the walking line is not observable from positions alone.
    """
    summed = np.einsum("nij,nkj->ik", floor_rotations, device_rotations)
    u, _, vt = np.linalg.svd(summed)
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    translation = np.median(floor_points - device_points @ rotation.T, axis=0)
    return Similarity(scale=1.0, rotation=rotation, translation=translation)


def is_collinear(points: np.ndarray, *, min_spread_m: float) -> bool:
    """True when the points' second principal spread (std, m) is below ``min_spread_m``."""
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    return len(points) < 3 or singular[1] / np.sqrt(len(points)) < min_spread_m


@dataclass(frozen=True, kw_only=True)
class DeviceAlignmentConfig:
    """Robust fitting settings.

    Attributes:
        with_scale: fit a similarity (monocular SLAM frames); False for metric AR frames.
        inlier_threshold_m: position residual of an inlier pair.
        iterations: RANSAC hypotheses (3-pair samples).
        min_pairs: pairs needed before a transform is reported.
        window: most recent pairs kept (the device's drift makes old pairs stale).
        min_spread_m: below this second principal spread, positions count as collinear.
        seed: RANSAC seed.
    """

    with_scale: bool = False
    inlier_threshold_m: float = 0.3
    iterations: int = 200
    min_pairs: int = 3
    window: int = 200
    min_spread_m: float = 0.2
    seed: int = 0


@dataclass
class AlignmentFit:
    """A fitted transform with its support.

    Attributes:
        transform: floor_from_device.
        inliers: (n,) bool over the pairs used.
        rms_m: position RMS residual over the inliers.
    """

    transform: Similarity
    inliers: np.ndarray
    rms_m: float


def residuals(transform: Similarity, device_points: np.ndarray, floor_points: np.ndarray) -> np.ndarray:
    """Position residual (m) of each pair under a transform."""
    return np.linalg.norm(transform.apply_points(device_points) - floor_points, axis=1)


def fit_alignment(device_poses: np.ndarray, floor_poses: np.ndarray, *,
                  config: DeviceAlignmentConfig = DeviceAlignmentConfig()) -> AlignmentFit:
    """RANSAC over 3-pair Umeyama fits, then a least-squares refit on the inliers.

    Arguments:
        device_poses: (n, 4, 4) camera-to-device poses.
        floor_poses: (n, 4, 4) camera-to-floorplan poses of the same frames (from the localizer).
        config: thresholds.

    Returns:
        The fit. Raises AlignmentError with fewer than ``min_pairs`` pairs.
    """
    device_poses, floor_poses = np.asarray(device_poses, dtype=float), np.asarray(floor_poses, dtype=float)
    if len(device_poses) != len(floor_poses):
        raise AlignmentError("device and floorplan pose lists differ in length")
    if len(device_poses) < config.min_pairs:
        raise AlignmentError(f"device-frame alignment needs >= {config.min_pairs} localized frames, "
                             f"got {len(device_poses)}")
    source, target = device_poses[:, :3, 3], floor_poses[:, :3, 3]
    if is_collinear(source, min_spread_m=config.min_spread_m):
        transform = orientation_alignment(device_poses[:, :3, :3], floor_poses[:, :3, :3], source, target)
        inliers = residuals(transform, source, target) <= config.inlier_threshold_m
        if inliers.sum() >= config.min_pairs:
            transform = orientation_alignment(device_poses[inliers, :3, :3], floor_poses[inliers, :3, :3],
                                              source[inliers], target[inliers])
    else:
        inliers = ransac_inliers(source, target, config=config)
        transform = umeyama(source[inliers], target[inliers], with_scale=config.with_scale)
    inliers = residuals(transform, source, target) <= config.inlier_threshold_m
    errors = residuals(transform, source[inliers], target[inliers])
    rms = float(np.sqrt(np.mean(errors**2))) if len(errors) else float("inf")
    return AlignmentFit(transform=transform, inliers=inliers, rms_m=rms)


def ransac_inliers(source: np.ndarray, target: np.ndarray, *, config: DeviceAlignmentConfig) -> np.ndarray:
    """Largest consensus set of 3-pair Umeyama hypotheses (all pairs if none beats 3)."""
    rng = np.random.default_rng(config.seed)
    best = np.ones(len(source), dtype=bool)
    best_count = 0
    for _ in range(config.iterations):
        sample = rng.choice(len(source), size=3, replace=False)
        if is_collinear(source[sample], min_spread_m=1e-3):
            continue
        hypothesis = umeyama(source[sample], target[sample], with_scale=config.with_scale)
        inliers = residuals(hypothesis, source, target) <= config.inlier_threshold_m
        if inliers.sum() > best_count:
            best, best_count = inliers, int(inliers.sum())
    return best if best_count >= 3 else np.ones(len(source), dtype=bool)


@dataclass
class DeviceFrameAlignment:
    """Keeps the floor_from_device transform of one pose-only device up to date.

    Feed it every frame the localizer placed (:meth:`add`); it refits on a sliding window and maps
    pose-only reports with :meth:`to_floor`.
    """

    config: DeviceAlignmentConfig = field(default_factory=DeviceAlignmentConfig)
    device_poses: deque = field(default_factory=deque)
    floor_poses: deque = field(default_factory=deque)
    fit: AlignmentFit | None = None

    def add(self, device_pose: np.ndarray, floor_pose: np.ndarray) -> AlignmentFit | None:
        """Record a pose pair and refit.

        Arguments:
            device_pose: 4x4 camera-to-device pose the device reported for a frame.
            floor_pose: 4x4 camera-to-floorplan pose the localizer found for the same frame.

        Returns:
            The current fit (None while fewer than ``min_pairs`` pairs).
        """
        self.device_poses.append(np.asarray(device_pose, dtype=float))
        self.floor_poses.append(np.asarray(floor_pose, dtype=float))
        while len(self.device_poses) > self.config.window:
            self.device_poses.popleft()
            self.floor_poses.popleft()
        if len(self.device_poses) >= self.config.min_pairs:
            self.fit = fit_alignment(np.stack(self.device_poses), np.stack(self.floor_poses), config=self.config)
        return self.fit

    @classmethod
    def from_pairs(cls, device_poses: np.ndarray, floor_poses: np.ndarray, *,
                   config: DeviceAlignmentConfig = DeviceAlignmentConfig()) -> DeviceFrameAlignment:
        """An alignment restored from stored pose pairs (n, 4, 4) each (the last ``window`` kept, refitted once)."""
        alignment = cls(config=config, device_poses=deque(np.asarray(device_poses, dtype=float)[-config.window:]),
                        floor_poses=deque(np.asarray(floor_poses, dtype=float)[-config.window:]))
        if len(alignment.device_poses) >= config.min_pairs:
            alignment.fit = fit_alignment(np.stack(alignment.device_poses), np.stack(alignment.floor_poses),
                                          config=config)
        return alignment

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The pose pairs kept: (device poses (n, 4, 4), floorplan poses (n, 4, 4))."""
        if not self.device_poses:
            return np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
        return np.stack(self.device_poses), np.stack(self.floor_poses)

    def to_floor(self, device_pose: np.ndarray) -> np.ndarray:
        """Camera-to-floorplan pose of a pose-only report. Raises AlignmentError before the first fit."""
        if self.fit is None:
            raise AlignmentError("this device has no floorplan alignment yet: send camera frames first")
        return self.fit.transform.apply_pose(np.asarray(device_pose, dtype=float))
