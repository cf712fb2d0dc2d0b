"""Visual fixes fused with the device's own odometry: an error-state Kalman filter on the camera pose.

A device that tracks itself (visual-inertial odometry) knows its motion well over a few metres but
drifts over many; a visual fix against the map does not drift but can be tens of centimetres off where
the view constrains it poorly (a wall seen straight on: a small turn and a sideways shift explain the
image almost equally). The filter carries the pose from frame to frame by the device's motion, its
uncertainty growing with the distance walked and the time passed (:class:`DriftModel`), and corrects
it with each visual fix weighted by the fix's information (:func:`evac.localize.pose.pose_information`,
inflated because the correspondences' errors are correlated). It also estimates the odometry's scale
error (the largest bias of visual-inertial odometry), so a device whose odometry over- or under-states
distances is corrected as it walks. The state's perturbation is world-frame: rotation vector about the
camera centre, centre shift (as in :func:`pose_information`), then the scale error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from evac.localize.pose import perturbed

__all__ = ["DriftModel", "PoseFilter"]

FLOOR_VARIANCE = 1e-10
"""Added to every axis of the process noise so the covariance stays invertible."""
STATE = 7
"""Rotation (3), centre (3), odometry scale error (1)."""


@dataclass(frozen=True, kw_only=True)
class DriftModel:
    """How fast a device's odometry drifts (the filter's process noise, standard deviations).

    The per-metre terms are taken as independent per step, though an odometry's heading error is a bias: a bias
    of ``b`` per step against a step noise of ``sigma`` leaves the filter ``b / sigma`` visual standard
    deviations behind it (its scale error, the other bias, is estimated). The defaults are three times the
    simulated tracker's rates (:class:`evac.synth.device.DriftConfig`: about 1.8 % of the distance and 0.11 deg
    per metre at a 0.28 m step), so such a lag stays a fraction of a visual fix's uncertainty.

    Attributes:
        position_per_m: position error per metre walked (visual-inertial odometry: about 1 % scale error plus a
            random walk).
        position_per_sqrt_s: position random walk with time (m per sqrt(s)).
        yaw_deg_per_m: heading error per metre walked (deg).
        yaw_deg_per_sqrt_s: heading random walk with time (gyroscope bias; deg per sqrt(s)).
        tilt_deg_per_sqrt_s: roll and pitch random walk (gravity is observed: small).
        scale_prior: standard deviation of the odometry's scale error before any fix has measured it.
        scale_per_sqrt_m: random walk of the scale error per sqrt(metre walked).
        visual_sigma_scale: a visual fix's first-order standard deviations are multiplied by this (its
            correspondences' errors are correlated: on the tuning walk hall-0 102 the wrong fixes were 10-20
            first-order standard deviations off).
    """

    position_per_m: float = 0.1
    position_per_sqrt_s: float = 0.005
    yaw_deg_per_m: float = 0.3
    yaw_deg_per_sqrt_s: float = 0.02
    tilt_deg_per_sqrt_s: float = 0.01
    scale_prior: float = 0.1
    scale_per_sqrt_m: float = 0.002
    visual_sigma_scale: float = 10.0

    def process_noise(self, *, walked_m: float, dt_s: float) -> np.ndarray:
        """Covariance (7 x 7) the odometry adds over one step of ``walked_m`` metres and ``dt_s`` seconds."""
        tilt = np.radians(self.tilt_deg_per_sqrt_s) ** 2 * dt_s
        yaw = np.radians(self.yaw_deg_per_m * walked_m) ** 2 + np.radians(self.yaw_deg_per_sqrt_s) ** 2 * dt_s
        position = (self.position_per_m * walked_m) ** 2 + self.position_per_sqrt_s ** 2 * dt_s
        scale = self.scale_per_sqrt_m ** 2 * walked_m
        return np.diag([tilt, tilt, yaw, position, position, position, scale]) + FLOOR_VARIANCE * np.eye(STATE)


@dataclass
class PoseFilter:
    """The fused camera pose, the odometry's scale error and their uncertainty.

    Attributes:
        pose: camera-to-world estimate (4 x 4).
        scale_error: the odometry's distances are ``1 + scale_error`` times too short (the true step is the
            odometry's times ``1 + scale_error``).
        covariance: (7 x 7) of the perturbation (world-frame rotation vector, centre shift, scale error).
        drift: the odometry's process noise.
    """

    pose: np.ndarray
    scale_error: float
    covariance: np.ndarray
    drift: DriftModel

    @classmethod
    def from_fix(cls, pose: np.ndarray, information: np.ndarray, *, drift: DriftModel) -> PoseFilter | None:
        """A filter started at a visual fix; None when its information is degenerate."""
        try:
            covariance = np.linalg.inv(information) * drift.visual_sigma_scale ** 2
        except np.linalg.LinAlgError:
            return None
        full = np.zeros((STATE, STATE))
        full[:6, :6], full[6, 6] = covariance, drift.scale_prior ** 2
        return cls(pose=np.array(pose, dtype=float), scale_error=0.0, covariance=full, drift=drift)

    def predict(self, motion: np.ndarray, *, dt_s: float) -> np.ndarray:
        """Move by the odometry's camera motion since the last frame (``motion``: the new camera in the old
        camera's frame, its translation corrected by the scale error); the uncertainty grows by the drift
        over the step. Returns the predicted pose."""
        step = self.pose[:3, :3] @ motion[:3, 3]  # the odometry's step, in the world
        moved = (1.0 + self.scale_error) * step
        transport = np.eye(STATE)
        transport[3:6, :3] = -skew(moved)  # a rotation error about the old centre moves the new one
        transport[3:6, 6] = step  # and so does a scale error
        pose = self.pose @ motion
        pose[:3, 3] = self.pose[:3, 3] + moved
        noise = self.drift.process_noise(walked_m=float(np.linalg.norm(moved)), dt_s=max(dt_s, 0.0))
        self.pose, self.covariance = pose, transport @ self.covariance @ transport.T + noise
        return self.pose

    def fuse(self, pose: np.ndarray, information: np.ndarray) -> np.ndarray:
        """Correct the estimate with a visual fix (camera-to-world ``pose``, its ``information``); returns
        the fused pose."""
        innovation = np.concatenate([Rotation.from_matrix(pose[:3, :3] @ self.pose[:3, :3].T).as_rotvec(),
                                     pose[:3, 3] - self.pose[:3, 3]])
        measured = np.zeros((STATE, STATE))
        measured[:6, :6] = information / self.drift.visual_sigma_scale ** 2
        posterior = np.linalg.inv(np.linalg.inv(self.covariance) + measured)
        correction = posterior[:, :6] @ measured[:6, :6] @ innovation
        self.pose = perturbed(self.pose, correction[:6])
        self.scale_error += float(correction[6])
        self.covariance = 0.5 * (posterior + posterior.T)
        return self.pose

    @property
    def position_std_m(self) -> float:
        """Standard deviation of the camera centre (m; root of the summed variances)."""
        return float(np.sqrt(np.trace(self.covariance[3:, 3:])))


def skew(vector: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[v]x``."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
