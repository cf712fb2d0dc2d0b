"""Device poses: the walk as an on-device tracker (VIO) reports it.

The tracker's frame is the device's own start frame: the first camera pose is the
identity (OpenCV axes: x right, y down, z forward at the first frame). Like real
visual-inertial odometry it keeps gravity (no roll/pitch drift) but accumulates
a heading (yaw) error and a scale error with distance walked, plus a small
random walk in position, so the error grows slowly from zero at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.core.trajectory import Trajectory


@dataclass(frozen=True, kw_only=True)
class DriftConfig:
    """Drift of the simulated tracker.

    Attributes:
        scale_error: standard deviation of the (constant) scale error of distances.
        yaw_per_metre: standard deviation of the heading drift rate (deg per metre walked).
        yaw_walk: heading random walk (deg per sqrt(metre)).
        position_walk: position random walk (m per sqrt(metre)).
    """

    scale_error: float = 0.01
    yaw_per_metre: float = 0.02
    yaw_walk: float = 0.05
    position_walk: float = 0.004


def device_trajectory(truth: Trajectory, *, seed: int, config: DriftConfig = DriftConfig()) -> Trajectory:
    """The ground-truth walk with tracker drift, in the device's start frame.

    Arguments:
        truth: camera-to-world ground truth.
        seed: draws the drift.
        config: drift magnitudes.
    """
    rng = np.random.default_rng([seed, 0xD21F7])
    positions = truth.positions
    steps = np.diff(positions, axis=0)
    walked = np.linalg.norm(steps, axis=1)
    scale = 1.0 + rng.normal(0.0, config.scale_error)
    rate = np.radians(rng.normal(0.0, config.yaw_per_metre))
    yaw_noise = np.radians(config.yaw_walk) * np.sqrt(walked) * rng.standard_normal(len(walked))
    yaw = np.concatenate([[0.0], np.cumsum(rate * walked + yaw_noise)])
    jitter = config.position_walk * np.sqrt(walked)[:, None] * rng.standard_normal((len(walked), 3))
    jitter[:, 2] *= 0.3  # height is well observed by a tracker
    c, s = np.cos(yaw[1:]), np.sin(yaw[1:])
    turned = np.column_stack([c * steps[:, 0] - s * steps[:, 1], s * steps[:, 0] + c * steps[:, 1], steps[:, 2]])
    drifted = positions[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(scale * turned + jitter, axis=0)])
    poses = truth.poses.copy()
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.zeros((len(yaw), 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    poses[:, :3, :3] = rz @ truth.poses[:, :3, :3]
    poses[:, :3, 3] = drifted
    start_inverse = np.linalg.inv(truth.poses[0])
    return Trajectory(timestamps=truth.timestamps.copy(), poses=start_inverse @ poses)
