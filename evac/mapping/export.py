"""A map bundle as a COLMAP model (cameras, images, points3D) and a PLY point cloud.

COLMAP's GUI, pycolmap and every tool that reads COLMAP models open it: one PINHOLE camera (the bundle's
keypoints are undistorted pixels), one image per keyframe named ``kf<index>_<timestamp>`` with its
keypoints and floorplan-frame pose, one 3D point per map point with its track.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from evac.mapping.bundle import MapBundle
from evac.mapping.triangulation import PointCloud, to_reconstruction


def to_colmap(bundle: MapBundle) -> pycolmap.Reconstruction:
    """The bundle as a pycolmap reconstruction: image id = keyframe + 1, camera id 1; the observed map points
    in map order (point ids 1, 2, ...; a point no keyframe observes has no track and is left out)."""
    observed = np.flatnonzero(bundle.feature_point >= 0)
    points = bundle.feature_point[observed]
    kept = np.unique(points)
    order = np.argsort(points, kind="stable")
    cloud = PointCloud(xyz=bundle.points_xyz[kept], obs_point=np.searchsorted(kept, points[order]),
                       obs_feature=observed[order])
    keyframe_of_feature = np.repeat(np.arange(bundle.num_keyframes), np.diff(bundle.keyframe_offsets))
    reconstruction = to_reconstruction(cloud, bundle.feature_xy, keyframe_of_feature, bundle.keyframe_offsets,
                                       bundle.keyframe_poses, bundle.camera)
    for k, stamp in enumerate(bundle.keyframe_timestamps):
        reconstruction.image(k + 1).name = f"kf{k:05d}_{stamp:.6f}"
    return reconstruction


def export_colmap(bundle: MapBundle, out: str | Path, *, ply: str | Path | None = None) -> pycolmap.Reconstruction:
    """Write the bundle as a binary COLMAP model into folder ``out`` (and the points as PLY to ``ply``)."""
    reconstruction = to_colmap(bundle)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    reconstruction.write(str(out))
    if ply is not None:
        Path(ply).parent.mkdir(parents=True, exist_ok=True)
        reconstruction.export_PLY(str(ply))
    return reconstruction
