"""Bundle adjustment with the keyframe poses free, each held near its placed position by a prior.

Structure-from-motion poses bent onto the anchors (:func:`mapping.alignment.warp_by_anchors`) and
levelled are good in the large (the anchors removed the drift) but no longer exactly consistent
with the image measurements: the warp moved them as a smooth field, not as the geometry asks.
Freeing them in a bundle adjustment with a position prior per keyframe (pycolmap's pose-prior
bundle adjuster, Cauchy loss so the few keyframes the warp could not place give way) lets the
points pull the poses back into agreement while the priors keep the anchored placement.

Measured on the school walk (13 anchors, 10 s apart): map points 6.4 -> 4.9 cm from the true
surfaces (median), wall residual 8.1 -> 6.0 cm, keyframes 4.7 -> 4.7 cm, rotation 0.47 -> 0.34 deg.
3 cm priors on the anchor keyframes with weak (0.3 m) ones elsewhere instead moved the keyframes'
median in plan from 3.9 to 5.1 cm, so every keyframe gets the same prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from evac.core.camera import Camera
from evac.mapping.triangulation import (PointCloud, TriangulationConfig, adjustment_options, quiet_pycolmap,
                                   to_reconstruction)


@dataclass(frozen=True, kw_only=True)
class PriorConfig:
    """Pose-prior bundle adjustment settings.

    Attributes:
        position_sigma_m: standard deviation of each keyframe's position prior.
    """

    position_sigma_m: float = 0.1


def adjust_with_position_priors(cloud: PointCloud, feature_xy: np.ndarray, feature_keyframe: np.ndarray,
                                keyframe_offsets: np.ndarray, poses: np.ndarray, registered: np.ndarray,
                                camera: Camera, *, config: PriorConfig = PriorConfig(),
                                triangulation: TriangulationConfig = TriangulationConfig()) -> np.ndarray:
    """Refine the registered keyframes' poses and the points, poses held by position priors.

    Arguments:
        cloud: points with global feature ids of their observations.
        feature_xy, feature_keyframe, keyframe_offsets: all keyframes' features.
        poses: (K, 4, 4) camera-to-world poses of all keyframes (unregistered ones have no observations).
        registered: (R,) keyframe indices whose poses are refined; their current positions are the priors.
        camera: intrinsics.
        config: prior strength.
        triangulation: loss and iterations of the adjustment.
    Returns:
        (R, 4, 4) refined camera-to-world poses of the registered keyframes.
    """
    reconstruction = to_reconstruction(cloud, feature_xy, feature_keyframe, keyframe_offsets, poses, camera)
    priors = [_position_prior(int(k), poses[k, :3, 3], config.position_sigma_m) for k in registered]
    problem = pycolmap.BundleAdjustmentConfig()
    for k in registered:
        problem.add_image(int(k) + 1)
    prior_options = pycolmap.PosePriorBundleAdjustmentOptions()
    prior_options.ceres.prior_position_loss_function_type = pycolmap.LossFunctionType.CAUCHY
    with quiet_pycolmap():
        pycolmap.create_pose_prior_bundle_adjuster(adjustment_options(triangulation), prior_options, problem, priors,
                                                   reconstruction).solve()
    return np.stack([np.linalg.inv(np.vstack([reconstruction.images[int(k) + 1].cam_from_world().matrix(),
                                              [0, 0, 0, 1]])) for k in registered])


def _position_prior(keyframe: int, position: np.ndarray, sigma: float) -> pycolmap.PosePrior:
    prior = pycolmap.PosePrior()
    prior.corr_data_id = pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, 1), keyframe + 1)
    prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
    prior.position = np.asarray(position, dtype=np.float64).copy()
    prior.position_covariance = np.eye(3) * sigma**2
    return prior
