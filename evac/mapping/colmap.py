"""COLMAP models: a map bundle out (cameras, images, points3D, and a PLY point cloud), poses in.

The export opens in COLMAP's GUI, pycolmap and every tool that reads COLMAP models: one PINHOLE camera (the
bundle's keypoints are undistorted pixels), one image per keyframe named ``kf<index>_<timestamp>`` with its
keypoints and floorplan-frame pose, one 3D point per map point with its track. A model's image poses
(``evac map build --device-poses MODEL_DIR``) are matched to the footage's frames by file name, else by
the timestamp the name ends with.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pycolmap

from evac.core.errors import EvacError
from evac.mapping.bundle import MapBundle
from evac.mapping.frames import IMAGE_SUFFIXES, Footage
from evac.mapping.triangulation import PointCloud, to_reconstruction


class ColmapModelError(EvacError):
    """A COLMAP model that cannot be read or matched to the footage."""


def model_poses(model_dir: str | Path, footage: Footage, frames: np.ndarray, *,
                tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The camera-to-world poses a COLMAP model holds for some footage frames.

    Arguments:
        model_dir: folder with cameras/images/points3D (.bin or .txt).
        frames: footage frame indices.
        tolerance_s: a name's timestamp matches a frame this close (s).
    Returns:
        (found (n,) bool, poses (n, 4, 4); identity where not found).
    """
    try:
        model = pycolmap.Reconstruction(str(model_dir))
    except (ValueError, RuntimeError) as err:
        raise ColmapModelError(f"{model_dir}: not a COLMAP model ({err})") from None
    by_name, by_time = {}, []
    for image in model.images.values():
        if not image.has_pose:
            continue
        pose = np.linalg.inv(np.vstack([image.cam_from_world().matrix(), [0, 0, 0, 1]]))
        name = Path(image.name).name
        by_name[name] = pose
        stem = Path(name).stem if Path(name).suffix.lower() in IMAGE_SUFFIXES else name  # kf00003_1341847980.72
        numbers = re.findall(r"\d+(?:\.\d+)?", stem)
        if numbers:
            by_time.append((float(numbers[-1]), pose))
    stamps = np.array([t for t, _ in by_time])
    found, poses = np.zeros(len(frames), dtype=bool), np.repeat(np.eye(4)[None], len(frames), axis=0)
    for i, frame in enumerate(frames):
        name = footage.images[frame].name if footage.images else None
        if name in by_name:
            found[i], poses[i] = True, by_name[name]
        elif len(stamps):
            nearest = int(np.argmin(np.abs(stamps - footage.timestamps[frame])))
            if abs(stamps[nearest] - footage.timestamps[frame]) <= tolerance_s:
                found[i], poses[i] = True, by_time[nearest][1]
    return found, poses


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
