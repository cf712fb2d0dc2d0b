"""Camera effects applied to rendered frames: motion blur, exposure drift, sensor noise.

All are off by default. Blur averages renders at poses spread over the exposure
time, which is the camera's, not the rate frames are kept at: a device films at 30 fps or more
and exposes a frame for at most one of its intervals, so a walk kept at 5 fps still has 33 ms
exposures (``VIDEO_EXPOSURE_MS``). Exposure drift is a slow auto-exposure-like gain; noise is Gaussian read
noise plus signal-dependent shot noise. Each is seeded per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from evac.core.trajectory import Trajectory
from evac.synth.noise import value_noise

VIDEO_EXPOSURE_MS = 1000.0 / 30.0
"""Longest exposure of a frame of 30 fps video (one frame interval): the default blur, the harshest
a device filming at 30 fps or faster can have, whatever rate its frames are sent at."""


@dataclass(frozen=True)
class Effects:
    """Which effects to apply.

    Attributes:
        noise: add sensor noise.
        blur: motion blur over ``exposure_ms``.
        exposure_drift: slowly varying exposure gain (about +-25 %).
        exposure_ms: exposure time in milliseconds (blur only).
        blur_pixels: blurred frames average renders spaced about this many pixels of image motion apart.
        max_blur_samples: at most this many renders per blurred frame.
    """

    noise: bool = False
    blur: bool = False
    exposure_drift: bool = False
    exposure_ms: float = VIDEO_EXPOSURE_MS
    blur_pixels: float = 2.0
    max_blur_samples: int = 16


def exposure_gain(t: float, *, seed: int) -> float:
    """Exposure gain at time ``t`` (s): a smooth wander within about exp(+-0.25)."""
    stamp = np.array([t / 4.0], dtype=np.float32)
    wander = 2.0 * value_noise(stamp, np.zeros_like(stamp), np.uint32(seed % 2**32), cell=1.0)[0] - 1.0
    return float(np.exp(0.25 * wander))


def sensor_noise(linear: np.ndarray, *, seed: int, frame: int) -> np.ndarray:
    """Add read noise (sigma 1.2 %) and shot noise (sigma 2 % at full scale) to a [0, 1] image."""
    rng = np.random.default_rng([seed, frame, 0x5E45])
    sigma = np.sqrt(0.012**2 + 0.02**2 * np.clip(linear, 0.0, 1.0))
    return linear + sigma * rng.standard_normal(linear.shape, dtype=np.float32)


def blur_poses(trajectory: Trajectory, index: int, *, focal: float, effects: Effects) -> np.ndarray:
    """Poses (k, 4, 4) spread over the exposure of frame ``index`` (centred on its timestamp).

    ``k`` grows with the image motion during the exposure (rotation, and translation seen at 1 m,
    times the focal length ``focal`` in pixels) so that the average shows a smear, not ghosts.
    """
    t = trajectory.timestamps
    half = 0.5e-3 * effects.exposure_ms
    ends = _interpolate(trajectory, np.clip(t[index] + np.array([-half, half]), t[0], t[-1]))
    turn = Rotation.from_matrix(ends[0, :3, :3].T @ ends[1, :3, :3]).magnitude()
    motion = focal * (turn + np.linalg.norm(ends[1, :3, 3] - ends[0, :3, 3]))
    samples = int(np.clip(np.ceil(motion / effects.blur_pixels), 2, effects.max_blur_samples))
    return _interpolate(trajectory, np.clip(t[index] + np.linspace(-half, half, samples), t[0], t[-1]))


def _interpolate(trajectory: Trajectory, times: np.ndarray) -> np.ndarray:
    """Poses at arbitrary times: linear in position, slerp in rotation between neighbouring samples."""
    t = trajectory.timestamps
    lo = np.clip(np.searchsorted(t, times) - 1, 0, max(len(t) - 2, 0))
    hi = np.minimum(lo + 1, len(t) - 1)
    out = np.tile(np.eye(4), (len(times), 1, 1))
    for k, (a, b, time) in enumerate(zip(lo, hi, times)):
        span = t[b] - t[a]
        w = 0.0 if span <= 0 else (time - t[a]) / span
        pair = Rotation.from_matrix(trajectory.poses[[a, b], :3, :3])
        out[k, :3, :3] = Slerp([0.0, 1.0], pair)([w]).as_matrix()[0]
        out[k, :3, 3] = (1 - w) * trajectory.poses[a, :3, 3] + w * trajectory.poses[b, :3, 3]
    return out
