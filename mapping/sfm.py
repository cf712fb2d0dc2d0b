"""Structure from motion without known poses: our ORB keypoints and matches -> pycolmap incremental mapping.

The keypoints (undistorted, so a ``PINHOLE`` camera with fixed intrinsics) and the
verified matches go into a fresh ``pycolmap.Database`` (one trivial rig and frame per
keyframe); pycolmap's geometric verification and ``incremental_mapping`` recover poses and
points. The largest model is kept; its scale and placement are arbitrary until aligned.
pycolmap's own matcher is not used (it aborts on ORB descriptors).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pycolmap

from evac.camera import Camera
from evac.errors import EvacError
from mapping.triangulation import PointCloud


class ReconstructionError(EvacError):
    """Structure from motion that found no usable model."""


def reconstruct_without_poses(flat, matches: np.ndarray, camera: Camera, *, seed: int = 0
                              ) -> tuple[PointCloud, np.ndarray, np.ndarray, float]:
    """Poses and points of the keyframes from matches alone.

    Arguments:
        flat: :class:`mapping.build.FlatFeatures` of the keyframes.
        matches: (m, 2) global feature index pairs (verified).
        camera: intrinsics of the (undistorted) keypoints.
        seed: pycolmap's random seed.
    Returns:
        (point cloud with global feature ids, camera-to-world poses (R, 4, 4) of the
        registered keyframes, their keyframe indices (R,), mean reprojection error px).
    """
    with tempfile.TemporaryDirectory(prefix="evac-sfm-") as work:
        database_path = Path(work) / "database.db"
        _write_database(database_path, flat, matches, camera, len(flat.offsets) - 1)
        pycolmap.geometric_verification(database_path)
        options = pycolmap.IncrementalPipelineOptions()
        options.ba_refine_focal_length = options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        options.num_threads = 1
        options.random_seed = seed
        options.multiple_models = True  # a failed model (e.g. started on a pure rotation) is not the end
        models = pycolmap.incremental_mapping(database_path, work, Path(work) / "sparse", options)
    if not models:
        raise ReconstructionError("structure from motion registered no images; record slower or give "
                                  "--device-poses")
    model = max(models.values(), key=lambda m: m.num_reg_images())
    return _from_reconstruction(model, flat)


def _write_database(path: Path, flat, matches: np.ndarray, camera: Camera, count: int) -> None:
    database = pycolmap.Database.open(path)
    try:
        camera_id = database.write_camera(pycolmap.Camera(
            model="PINHOLE", width=camera.width, height=camera.height,
            params=[camera.fx, camera.fy, camera.cx, camera.cy]))
        rig = pycolmap.Rig()
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id))
        rig_id = database.write_rig(rig)
        for k in range(count):
            image_id = database.write_image(pycolmap.Image(name=f"kf{k:05d}", camera_id=camera_id))
            frame = pycolmap.Frame()
            frame.rig_id = rig_id
            frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id), image_id))
            database.write_frame(frame)
            database.write_keypoints(image_id, flat.xy[flat.offsets[k]:flat.offsets[k + 1]].astype(np.float32))
        keyframe_a, keyframe_b = flat.keyframe[matches[:, 0]], flat.keyframe[matches[:, 1]]
        pair_ids = keyframe_a * count + keyframe_b
        for pair in np.unique(pair_ids):
            rows = matches[pair_ids == pair]
            a, b = int(pair // count), int(pair % count)
            local = np.stack([rows[:, 0] - flat.offsets[a], rows[:, 1] - flat.offsets[b]], axis=1)
            database.write_matches(a + 1, b + 1, local.astype(np.uint32))
    finally:
        database.close()


def _from_reconstruction(model: pycolmap.Reconstruction, flat) -> tuple[PointCloud, np.ndarray, np.ndarray, float]:
    registered = np.array(sorted(i - 1 for i in model.reg_image_ids()), dtype=np.int64)
    poses = np.stack([np.linalg.inv(np.vstack([model.images[int(k) + 1].cam_from_world().matrix(), [0, 0, 0, 1]]))
                      for k in registered])
    xyz, obs_point, obs_feature = [], [], []
    for index, point in enumerate(model.points3D.values()):
        xyz.append(point.xyz)
        for element in point.track.elements:
            obs_point.append(index)
            obs_feature.append(flat.offsets[element.image_id - 1] + element.point2D_idx)
    cloud = PointCloud(xyz=np.array(xyz).reshape(-1, 3), obs_point=np.array(obs_point, dtype=np.int64),
                       obs_feature=np.array(obs_feature, dtype=np.int64))
    return cloud, poses, registered, float(model.compute_mean_reprojection_error())
