"""``evac map export``: a COLMAP model that pycolmap reads back with the bundle's poses and points."""

from __future__ import annotations

import numpy as np
import pycolmap

from evac.cli import main
from evac.mapping.bundle import save_bundle


def test_colmap_export_round_trips_through_pycolmap(toy_bundle, tmp_path, capsys):
    bundle_dir = save_bundle(toy_bundle, tmp_path / "bundle")
    out, ply = tmp_path / "colmap", tmp_path / "points.ply"
    assert main(["map", "export", "--map", str(bundle_dir), "--colmap", str(out), "--ply", str(ply)]) == 0
    model = pycolmap.Reconstruction(str(out))
    assert model.num_images() == toy_bundle.num_keyframes and model.num_cameras() == 1
    camera = model.camera(1)
    assert np.allclose(camera.params, [toy_bundle.camera.fx, toy_bundle.camera.fy, toy_bundle.camera.cx,
                                       toy_bundle.camera.cy])
    for k, pose in enumerate(toy_bundle.keyframe_poses):
        image = model.image(k + 1)
        assert np.allclose(image.cam_from_world().matrix(), np.linalg.inv(pose)[:3], atol=1e-9)
        offsets = toy_bundle.keyframe_offsets
        assert np.allclose(np.array([p.xy for p in image.points2D]), toy_bundle.feature_xy[offsets[k]:offsets[k + 1]])
    observed = np.bincount(toy_bundle.feature_point[toy_bundle.feature_point >= 0], minlength=len(toy_bundle.points_xyz))
    xyz = np.array([model.point3D(i).xyz for i in sorted(model.point3D_ids())])
    lengths = np.array([model.point3D(i).track.length() for i in sorted(model.point3D_ids())])
    assert np.allclose(xyz, toy_bundle.points_xyz[observed > 0]) and np.array_equal(lengths, observed[observed > 0])
    for point_id in model.point3D_ids():  # each track element is the keypoint the point projects to
        point = model.point3D(point_id)
        for element in point.track.elements:
            image = model.image(element.image_id)
            local = image.cam_from_world() * point.xyz
            projected = camera.calibration_matrix() @ (local / local[2])
            assert np.allclose(projected[:2], image.points2D[element.point2D_idx].xy, atol=1e-3)
    assert ply.read_bytes().startswith(b"ply")
    assert "exported" in capsys.readouterr().out


def test_a_colmap_model_gives_poses_by_file_name_or_timestamp(toy_bundle, tmp_path):
    from evac.mapping.colmap import export_colmap, model_poses
    from evac.mapping.frames import Footage

    export_colmap(toy_bundle, tmp_path / "model")
    stamps = np.r_[toy_bundle.keyframe_timestamps, 9.0]  # one frame the model does not hold
    by_time = Footage(path=tmp_path, timestamps=stamps)
    found, poses = model_poses(tmp_path / "model", by_time, np.arange(len(stamps)), tolerance_s=0.01)
    assert found.tolist() == [True] * toy_bundle.num_keyframes + [False]
    assert np.allclose(poses[:-1], toy_bundle.keyframe_poses)
    names = tuple(tmp_path / f"kf{k:05d}_{t:.6f}" for k, t in enumerate(toy_bundle.keyframe_timestamps))
    by_name = Footage(path=tmp_path, timestamps=np.arange(6) + 100.0, images=names)  # timestamps all off
    found, poses = model_poses(tmp_path / "model", by_name, np.arange(6), tolerance_s=0.01)
    assert found.all() and np.allclose(poses, toy_bundle.keyframe_poses)
