"""Absolute pose from 2D-3D correspondences: PnP RANSAC and ORB-SLAM-style motion-only refinement.

Poses here are ``cam_from_world`` 4x4 matrices (world point -> camera point, OpenCV axes) because
projection needs them; the localizer turns them into camera-to-world at its boundary.
Keypoints are undistorted pixels, so the camera is a plain pinhole.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap
from scipy.spatial.transform import Rotation

from evac.core.camera import Camera
from evac.core.geometry import project

CHI2_2DOF_95 = 5.991
"""Chi-square 95% quantile for 2 degrees of freedom: ORB-SLAM's outlier test on pixel residuals."""


@dataclass(frozen=True, kw_only=True)
class PnPConfig:
    """Settings of PnP RANSAC and of the motion-only refinement rounds.

    Attributes:
        ransac_max_error_px: RANSAC inlier threshold in pixels.
        ransac_min_inlier_ratio: lower bound on the inlier ratio used to size RANSAC.
        ransac_max_trials: RANSAC iteration cap.
        refine_rounds: rounds of refine-then-reclassify (ORB-SLAM uses 4).
        refine_iterations: solver iterations per round (ORB-SLAM uses 10).
        chi2_threshold: squared-residual threshold in units of the octave's sigma^2.
        scale_factor: ORB pyramid scale; sigma^2 of octave o is ``scale_factor ** (2 o)``.
        seed: RANSAC seed (-1: random).
    """

    ransac_max_error_px: float = 4.0
    ransac_min_inlier_ratio: float = 0.1
    ransac_max_trials: int = 1000
    refine_rounds: int = 4
    refine_iterations: int = 10
    chi2_threshold: float = CHI2_2DOF_95
    scale_factor: float = 1.2
    seed: int = 0


@dataclass
class PoseEstimate:
    """A camera pose with the correspondences that support it.

    Attributes:
        cam_from_world: 4x4 world-to-camera transform.
        inliers: (m,) bool per correspondence.
    """

    cam_from_world: np.ndarray
    inliers: np.ndarray

    @property
    def num_inliers(self) -> int:
        """How many correspondences agree with the pose."""
        return int(self.inliers.sum())


def colmap_camera(camera: Camera) -> pycolmap.Camera:
    """The pinhole pycolmap camera of the (undistorted) intrinsics."""
    return pycolmap.Camera(model="PINHOLE", width=int(camera.width), height=int(camera.height),
                           params=[camera.fx, camera.fy, camera.cx, camera.cy])


def rigid_matrix(rigid: pycolmap.Rigid3d) -> np.ndarray:
    """4x4 matrix of a pycolmap rigid transform."""
    matrix = np.eye(4)
    matrix[:3] = rigid.matrix()
    return matrix


def octave_sigma2(octaves: np.ndarray, *, scale_factor: float = 1.2) -> np.ndarray:
    """Keypoint position variance per ORB octave: ``scale_factor ** (2 octave)``."""
    return np.power(scale_factor, 2.0 * np.asarray(octaves, dtype=float))


def chi2_inliers(cam_from_world: np.ndarray, points2d: np.ndarray, points3d: np.ndarray, octaves: np.ndarray,
                 camera: Camera, *, config: PnPConfig = PnPConfig()) -> np.ndarray:
    """Correspondences whose squared reprojection error is within ``chi2 * sigma^2`` and in front."""
    uv, depth = project(camera, cam_from_world, points3d)
    squared = np.sum((uv - points2d) ** 2, axis=1)
    return (depth > 0) & (squared <= config.chi2_threshold * octave_sigma2(octaves, scale_factor=config.scale_factor))


def estimate_pose(points2d: np.ndarray, points3d: np.ndarray, camera: Camera, *,
                  config: PnPConfig = PnPConfig()) -> PoseEstimate | None:
    """PnP LO-RANSAC plus non-linear refinement (``pycolmap.estimate_and_refine_absolute_pose``).

    Arguments:
        points2d: (m, 2) undistorted pixels.
        points3d: (m, 3) world points.
        camera: pinhole intrinsics.
        config: thresholds.

    Returns:
        The pose and RANSAC inliers, or None when fewer than 4 correspondences or no model.
    """
    if len(points2d) < 4:
        return None
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = config.ransac_max_error_px
    options.ransac.min_inlier_ratio = config.ransac_min_inlier_ratio
    options.ransac.max_num_trials = config.ransac_max_trials
    options.ransac.random_seed = config.seed
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.max_num_iterations = config.refine_iterations * config.refine_rounds
    result = pycolmap.estimate_and_refine_absolute_pose(
        np.ascontiguousarray(points2d, dtype=float), np.ascontiguousarray(points3d, dtype=float),
        colmap_camera(camera), options, refinement)
    if result is None:
        return None
    return PoseEstimate(cam_from_world=rigid_matrix(result["cam_from_world"]),
                        inliers=np.asarray(result["inlier_mask"], dtype=bool).ravel())


def refine_pose(cam_from_world: np.ndarray, points2d: np.ndarray, points3d: np.ndarray, octaves: np.ndarray,
                camera: Camera, *, config: PnPConfig = PnPConfig()) -> PoseEstimate:
    """Motion-only refinement in rounds, as ORB-SLAM's ``Optimizer::PoseOptimization``.

    The first round uses every correspondence (the robust loss absorbs outliers, and a pose guess
    from a motion model may be pixels off); each round refines the pose on the current inliers
    (``pycolmap.refine_absolute_pose``, Cauchy loss at ``sqrt(chi2)`` pixels), then re-classifies every
    correspondence by its chi-square test, so outliers may come back. Rounds stop early once the
    inlier set no longer changes.

    Arguments:
        cam_from_world: 4x4 initial pose.
        points2d: (m, 2) undistorted pixels.
        points3d: (m, 3) world points.
        octaves: (m,) ORB octave of each keypoint (sets the residual's sigma).
        camera: pinhole intrinsics.
        config: rounds, iterations and chi-square threshold.

    Returns:
        The refined pose and its chi-square inliers (the initial pose when there are fewer than
        4 correspondences).
    """
    points2d = np.ascontiguousarray(points2d, dtype=float)
    points3d = np.ascontiguousarray(points3d, dtype=float)
    pose = np.array(cam_from_world, dtype=float)
    inliers = np.ones(len(points2d), dtype=bool)
    options = pycolmap.AbsolutePoseRefinementOptions()
    options.max_num_iterations = config.refine_iterations
    options.loss_function_scale = float(np.sqrt(config.chi2_threshold))
    colmap_cam = colmap_camera(camera)
    for _ in range(config.refine_rounds):
        if inliers.sum() < 4:
            break
        result = pycolmap.refine_absolute_pose(pycolmap.Rigid3d(pose[:3]), points2d, points3d, inliers,
                                               colmap_cam, options)
        if result is None:
            break
        pose = rigid_matrix(result["cam_from_world"])
        previous, inliers = inliers, chi2_inliers(pose, points2d, points3d, octaves, camera, config=config)
        if np.array_equal(previous, inliers):  # converged: the same set would give the same pose
            break
    return PoseEstimate(cam_from_world=pose, inliers=chi2_inliers(pose, points2d, points3d, octaves, camera,
                                                                  config=config))


def pose_information(cam_from_world: np.ndarray, points2d: np.ndarray, points3d: np.ndarray, octaves: np.ndarray,
                     camera: Camera, *, scale_factor: float = 1.2) -> np.ndarray:
    """Gauss-Newton information ``J^T W J`` (6 x 6) of a pose from its inlier correspondences.

    The pose is perturbed in the world frame: rotation vector ``d[:3]`` about the camera centre
    (``R <- exp(d[:3]) R`` of camera-to-world) and centre shift ``d[3:]`` (m); the keypoints' ORB sigma
    (``scale_factor ** octave`` pixels) is the noise. The Jacobian is taken numerically.
    """
    world_from_cam = np.linalg.inv(cam_from_world)
    sigma = np.power(scale_factor, np.asarray(octaves, dtype=float))[:, None]

    def residuals(delta: np.ndarray) -> np.ndarray:
        uv, _ = project(camera, np.linalg.inv(perturbed(world_from_cam, delta)), points3d)
        return ((uv - points2d) / sigma).ravel()

    step = 1e-6
    base = residuals(np.zeros(6))
    jacobian = np.column_stack([(residuals(step * np.eye(6)[k]) - base) / step for k in range(6)])
    return jacobian.T @ jacobian


def perturbed(world_from_cam: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """A camera-to-world pose moved by a world-frame perturbation (rotation vector, centre shift)."""
    pose = np.array(world_from_cam, dtype=float)
    pose[:3, :3] = Rotation.from_rotvec(delta[:3]).as_matrix() @ pose[:3, :3]
    pose[:3, 3] = pose[:3, 3] + delta[3:]
    return pose


def standard_deviations(information: np.ndarray) -> tuple[float, float]:
    """First-order uncertainty of a pose from its :func:`pose_information`: (camera-centre standard deviation in
    metres, rotation standard deviation in degrees), each the root of the summed variances over the three axes;
    inf when it is degenerate. A pose resting on a small, nearly planar patch comes out with a large uncertainty
    even when its reprojection errors are small."""
    try:
        covariance = np.linalg.inv(information)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    variances = np.clip(np.diag(covariance), 0.0, None)
    return float(np.sqrt(variances[3:].sum())), float(np.degrees(np.sqrt(variances[:3].sum())))


def spatial_support(points2d: np.ndarray, camera: Camera, *, grid: tuple[int, int] = (8, 6), cap: int = 5) -> int:
    """How widely a pose's correspondences spread over the image: counts per grid cell, capped, summed.

    Map-point errors are correlated within a small patch (a sign's repeated letters, one poster), so
    many inliers on one patch do not constrain a pose the way the same number spread over the view
    do; the first-order uncertainty treats them as independent and comes out too small.

    Arguments:
        points2d: (m, 2) pixels of the inlier keypoints.
        camera: the image size.
        grid: cells across and down.
        cap: most correspondences counted per cell.

    Returns:
        The capped count (at most ``grid[0] * grid[1] * cap``).
    """
    points2d = np.asarray(points2d, dtype=float).reshape(-1, 2)
    column = np.clip((points2d[:, 0] * grid[0] / camera.width).astype(int), 0, grid[0] - 1)
    row = np.clip((points2d[:, 1] * grid[1] / camera.height).astype(int), 0, grid[1] - 1)
    counts = np.bincount(row * grid[0] + column, minlength=grid[0] * grid[1])
    return int(np.minimum(counts, cap).sum())


def pose_difference(cam_from_world: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(camera-centre distance in metres, rotation angle in degrees) between two world-to-camera poses."""
    relative = cam_from_world @ np.linalg.inv(reference)
    turn = np.degrees(np.arccos(np.clip((np.trace(relative[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(relative[:3, :3].T @ relative[:3, 3])), float(turn)
