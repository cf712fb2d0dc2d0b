"""Map points from feature tracks and known keyframe poses: multi-view DLT, checks, pycolmap bundle adjustment.

Keypoints are undistorted pixels, so the camera is a pinhole (``PINHOLE`` in COLMAP terms).
Observations that project farther than ``max_error_px`` from their keypoint, or lie behind
a camera, are dropped; a point needs ``min_views`` observations and a triangulation angle
of at least ``min_angle_deg`` between its two most different rays.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pycolmap

from evac.core.camera import Camera
from evac.core.geometry import project
from evac.core.logs import native_stderr_to_logging
from evac.mapping.tracks import Tracks

PYCOLMAP_LOG = logging.getLogger("evac.mapping.pycolmap")
"""Where pycolmap's glog lines go (:func:`quiet_pycolmap`)."""


@dataclass(frozen=True, kw_only=True)
class TriangulationConfig:
    """Point acceptance and bundle adjustment settings (this project's values).

    Attributes:
        max_error_px: largest reprojection error (pixels) of an observation that is kept.
        min_views: fewest keyframes observing a point.
        min_angle_deg: least parallax (degrees) of a point: twice the largest angle between one of its
            viewing rays and their mean.
        min_depth_m: least depth (metres) of a point in front of each observing camera.
        ba_iterations: Ceres iterations of the bundle adjustment (pycolmap).
        loss_scale_px: scale (pixels) of the robust loss of the bundle adjustment.
    """

    max_error_px: float = 3.0
    min_views: int = 2
    min_angle_deg: float = 2.0
    min_depth_m: float = 0.1
    ba_iterations: int = 50
    loss_scale_px: float = 1.0


@dataclass
class PointCloud:
    """Triangulated points and their observations (global feature ids).

    Attributes:
        xyz: (P, 3) world points.
        obs_point: (O,) point id of each observation, sorted.
        obs_feature: (O,) global feature index of each observation.
    """

    xyz: np.ndarray
    obs_point: np.ndarray
    obs_feature: np.ndarray


def world_to_camera(poses: np.ndarray) -> np.ndarray:
    """(K, 3, 4) ``[R | t]`` world-to-camera from (K, 4, 4) camera-to-world poses."""
    rotation = np.transpose(poses[:, :3, :3], (0, 2, 1))
    translation = -np.einsum("kij,kj->ki", rotation, poses[:, :3, 3])
    return np.concatenate([rotation, translation[:, :, None]], axis=2)


def triangulate_tracks(tracks: Tracks, feature_xy: np.ndarray, feature_keyframe: np.ndarray, poses: np.ndarray,
                       camera: Camera, config: TriangulationConfig = TriangulationConfig()) -> PointCloud:
    """Triangulate every track with the keyframe poses, dropping bad observations (two rounds)."""
    extrinsics = world_to_camera(poses)
    track, feature = tracks.track, tracks.feature
    for _ in range(2):
        xyz = _dlt(track, feature_xy[feature], extrinsics[feature_keyframe[feature]], camera)
        pixels, depth = project(camera, extrinsics[feature_keyframe[feature]], xyz[track])
        good = (np.linalg.norm(pixels - feature_xy[feature], axis=1) <= config.max_error_px) & \
               (depth >= config.min_depth_m)
        track, feature = track[good], feature[good]
    points = _accepted(track, feature, xyz, poses[:, :3, 3][feature_keyframe[feature]], config)
    keep = points[track] >= 0
    return PointCloud(xyz=xyz[points >= 0].reshape(-1, 3),
                      obs_point=points[track[keep]], obs_feature=feature[keep])


def _dlt(track: np.ndarray, xy: np.ndarray, extrinsics: np.ndarray, camera: Camera) -> np.ndarray:
    """Linear multi-view triangulation of every track id (rows of NaN for tracks without observations)."""
    count = int(track.max()) + 1 if len(track) else 0
    normalised = np.stack([(xy[:, 0] - camera.cx) / camera.fx, (xy[:, 1] - camera.cy) / camera.fy], axis=1)
    rows = np.concatenate([normalised[:, :1] * extrinsics[:, 2] - extrinsics[:, 0],
                           normalised[:, 1:] * extrinsics[:, 2] - extrinsics[:, 1]], axis=1).reshape(-1, 2, 4)
    normal = np.zeros((count, 4, 4))
    np.add.at(normal, track, np.einsum("nri,nrj->nij", rows, rows))  # A^T A summed per track
    _, vectors = np.linalg.eigh(normal)
    homogeneous = vectors[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return homogeneous[:, :3] / homogeneous[:, 3:]


def _accepted(track: np.ndarray, feature: np.ndarray, xyz: np.ndarray, centres: np.ndarray,
              config: TriangulationConfig) -> np.ndarray:
    """New point id per track id, -1 for rejected tracks (too few views, too little parallax)."""
    count = len(xyz)
    views = np.bincount(track, minlength=count)
    rays = xyz[track] - centres
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    mean = np.zeros((count, 3))
    np.add.at(mean, track, rays)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    # the widest ray spread: twice the largest angle to the mean ray bounds the max pairwise angle
    spread = np.full(count, 0.0)
    np.maximum.at(spread, track, np.degrees(np.arccos(np.clip(np.sum(rays * mean[track], axis=1), -1, 1))))
    ok = (views >= config.min_views) & (2 * spread >= config.min_angle_deg) & np.isfinite(xyz).all(axis=1)
    ids = np.full(count, -1, dtype=np.int64)
    ids[ok] = np.arange(int(ok.sum()))
    return ids


def bundle_adjust(cloud: PointCloud, feature_xy: np.ndarray, feature_keyframe: np.ndarray, keyframe_offsets: np.ndarray,
                  poses: np.ndarray, camera: Camera, config: TriangulationConfig = TriangulationConfig()
                  ) -> tuple[PointCloud, np.ndarray, float]:
    """Refine the points with pycolmap bundle adjustment, the keyframe poses held fixed.

    Returns:
        (refined cloud with observations above ``max_error_px`` dropped, refined poses (K, 4, 4),
        mean reprojection error in pixels over the kept observations).
    """
    reconstruction = to_reconstruction(cloud, feature_xy, feature_keyframe, keyframe_offsets, poses, camera)
    options = adjustment_options(config)
    options.refine_rig_from_world = False  # freeing the poses (all but every 10th) was measured worse
    with quiet_pycolmap():
        pycolmap.bundle_adjustment(reconstruction, options)
    refined_poses = poses
    xyz = np.array([reconstruction.points3D[i + 1].xyz for i in range(len(cloud.xyz))]).reshape(-1, 3)
    extrinsics = world_to_camera(refined_poses)[feature_keyframe[cloud.obs_feature]]
    pixels, depth = project(camera, extrinsics, xyz[cloud.obs_point])
    error = np.linalg.norm(pixels - feature_xy[cloud.obs_feature], axis=1)
    good = (error <= config.max_error_px) & (depth > config.min_depth_m)
    kept = _renumber(PointCloud(xyz=xyz, obs_point=cloud.obs_point[good], obs_feature=cloud.obs_feature[good]),
                     min_views=config.min_views)
    return kept, refined_poses, float(error[good].mean()) if good.any() else float("nan")


@contextmanager
def quiet_pycolmap() -> Iterator[None]:
    """Inside the block pycolmap logs warnings and errors only (no per-image or timer lines), and through
    :mod:`logging` (logger ``evac.mapping.pycolmap``), not straight onto stderr."""
    level, pycolmap.logging.minloglevel = pycolmap.logging.minloglevel, 1
    try:
        with native_stderr_to_logging(PYCOLMAP_LOG):
            yield
    finally:
        pycolmap.logging.minloglevel = level


def adjustment_options(config: TriangulationConfig = TriangulationConfig()) -> pycolmap.BundleAdjustmentOptions:
    """pycolmap bundle adjustment options: fixed intrinsics, Huber loss, one thread, quiet."""
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_principal_point = options.refine_extra_params = False
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.HUBER
    options.ceres.loss_function_scale = config.loss_scale_px
    options.ceres.solver_options.max_num_iterations = config.ba_iterations
    options.ceres.solver_options.num_threads = 1
    return options


def to_reconstruction(cloud: PointCloud, feature_xy: np.ndarray, feature_keyframe: np.ndarray,
                      keyframe_offsets: np.ndarray, poses: np.ndarray, camera: Camera) -> pycolmap.Reconstruction:
    """A pycolmap reconstruction of the keyframes (image id = keyframe + 1, camera id 1) and the points."""
    reconstruction = pycolmap.Reconstruction()
    reconstruction.add_camera_with_trivial_rig(pycolmap.Camera(
        model="PINHOLE", width=camera.width, height=camera.height,
        params=[camera.fx, camera.fy, camera.cx, camera.cy], camera_id=1))
    extrinsics = world_to_camera(poses)
    for k in range(len(poses)):
        keypoints = feature_xy[keyframe_offsets[k]:keyframe_offsets[k + 1]].astype(np.float64)
        image = pycolmap.Image(name=f"kf{k:05d}", keypoints=keypoints, camera_id=1, image_id=k + 1)
        reconstruction.add_image_with_trivial_frame(image, pycolmap.Rigid3d(extrinsics[k]))
    starts = np.searchsorted(cloud.obs_point, np.arange(len(cloud.xyz) + 1))
    for p in range(len(cloud.xyz)):
        features = cloud.obs_feature[starts[p]:starts[p + 1]]
        elements = [pycolmap.TrackElement(int(feature_keyframe[f]) + 1, int(f - keyframe_offsets[feature_keyframe[f]]))
                    for f in features]
        reconstruction.add_point3D(cloud.xyz[p], pycolmap.Track(elements))
    return reconstruction


def _renumber(cloud: PointCloud, *, min_views: int) -> PointCloud:
    """Drop points with fewer than ``min_views`` observations left and renumber the rest densely."""
    views = np.bincount(cloud.obs_point, minlength=len(cloud.xyz))
    ok = views >= min_views
    ids = np.full(len(cloud.xyz), -1, dtype=np.int64)
    ids[ok] = np.arange(int(ok.sum()))
    keep = ok[cloud.obs_point]
    order = np.argsort(ids[cloud.obs_point[keep]], kind="stable")
    return PointCloud(xyz=cloud.xyz[ok], obs_point=ids[cloud.obs_point[keep]][order],
                      obs_feature=cloud.obs_feature[keep][order])
