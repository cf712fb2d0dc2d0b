"""End to end: synthetic footage of the small floor -> `evac map build` -> bundle checked against ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evac.cli import main as evac
from evac.core.trajectory import read_tum
from evac.floorplan.bundled import path as bundled_path
from evac.core.errors import AlignmentError
from evac.mapping.alignment import read_anchors, write_anchors, similarity_2d, warp_by_anchors
from evac.mapping.bundle import load_bundle
from evac.core.errors import FootageError
from evac.mapping.frames import open_footage
from evac.synth.footage import cached_walk

from truth import assert_poses_close, surface_distance

CLIP = {"walk": "mapping", "seconds": 40.0, "fps": 2.5, "seed": 3, "width": 480, "height": 360}


@pytest.fixture(scope="module")
def clip():
    return cached_walk(bundled_path("small"), progress=False, **CLIP)


@pytest.fixture(scope="module")
def built(clip, tmp_path_factory):
    """A map built from the drifting device poses and anchors taken from ground truth every 4 s."""
    work = tmp_path_factory.mktemp("map")
    truth = read_tum(clip / "groundtruth.txt")
    write_anchors(truth, work / "anchors.csv", every=int(4 * CLIP["fps"]))
    code = evac(["map", "build", "--footage", str(clip / "frames"), "--camera", str(clip / "camera.yaml"),
                 "--floorplan", str(bundled_path("small")), "--device-poses", str(clip / "device_poses.txt"),
                 "--anchors", str(work / "anchors.csv"), "--out", str(work / "map")])
    assert code == 0
    return work, truth


@pytest.mark.slow
def test_keyframes_and_points_match_ground_truth(built, small_plan):
    work, truth = built
    bundle = load_bundle(work / "map", floorplan=small_plan)
    found, true_poses = truth.at(bundle.keyframe_timestamps)
    assert found.all() and bundle.num_keyframes >= 8
    assert_poses_close(bundle.keyframe_poses, true_poses, translation_m=0.05, rotation_deg=1.0, statistic="median")
    distance = surface_distance(small_plan, bundle.points_xyz)
    assert bundle.num_points > 1000 and np.median(distance) < 0.05
    assert bundle.stats["mean_reprojection_px"] < 1.5 and len(bundle.covisibility) > 0
    assert (work / "map" / "overview.png").stat().st_size > 10_000
    fusion = bundle.stats["fusion"]  # fusion ran and lengthened the tracks
    assert fusion["observations_added"] > 0 and fusion["mean_views_after"] > fusion["mean_views_before"]


@pytest.mark.slow
def test_map_info_json_and_keyframe_export(built, capsys):
    work, truth = built
    capsys.readouterr()
    assert evac(["map", "info", "--map", str(work / "map"), "--json", "--keyframes", str(work / "kf.txt")]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in ("keyframes", "map_points", "mean_reprojection_px", "alignment_residual_m", "build_seconds", "fusion"):
        assert info[key] is not None
    exported = read_tum(work / "kf.txt")
    assert len(exported) == info["keyframes"]
    assert np.all(np.isin(np.round(exported.timestamps, 4), np.round(truth.timestamps, 4)))


def test_cli_refuses_bad_input(tmp_path, clip, capsys):
    base = ["map", "build", "--footage", str(clip / "frames"), "--camera", str(clip / "camera.yaml"),
            "--floorplan", str(bundled_path("small")), "--out", str(tmp_path / "map")]
    assert evac(base) == 2  # neither device poses nor anchors: scale and place unknown
    (tmp_path / "one.csv").write_text("frame,x,y\n0,1,2\n")
    assert evac(base + ["--anchors", str(tmp_path / "one.csv")]) == 2
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "manifest.json").write_text("{")
    assert evac(["map", "info", "--map", str(corrupt)]) == 2
    assert "corrupt manifest" in capsys.readouterr().err


def test_footage_folder_timestamps_come_from_meta(clip):
    footage = open_footage(clip / "frames")
    truth = read_tum(clip / "groundtruth.txt")
    assert len(footage) == len(truth) and np.allclose(footage.timestamps, truth.timestamps, atol=1e-6)
    with pytest.raises(FootageError):
        open_footage(clip / "nothing-here")


def test_anchor_warp_undoes_heading_and_scale_drift():
    times = np.linspace(0, 60, 301)
    truth = np.column_stack([np.cos(times / 10) * 20, np.sin(times / 7) * 10, np.full_like(times, 1.6)])
    yaw, scale = np.radians(0.05) * times, 1 + 0.0005 * times  # drift growing with time
    drifted = np.column_stack([scale * (np.cos(yaw) * truth[:, 0] - np.sin(yaw) * truth[:, 1]),
                               scale * (np.sin(yaw) * truth[:, 0] + np.cos(yaw) * truth[:, 1]), truth[:, 2]])
    poses = np.repeat(np.eye(4)[None], len(times), axis=0)
    poses[:, :3, 3] = drifted
    anchors = np.arange(0, len(times), 25)
    warped = warp_by_anchors(poses, times, times[anchors], drifted[anchors], truth[anchors, :2])
    error = np.linalg.norm(warped[:, :2, 3] - truth[:, :2], axis=1)
    assert np.median(error) < 0.03 and error.max() < 0.06
    plain = similarity_2d(drifted[anchors, :2], truth[anchors, :2])
    assert np.median(np.linalg.norm(plain.apply_points(drifted)[:, :2] - truth[:, :2], axis=1)) > 5 * np.median(error)


def test_read_anchors_checks_rows(tmp_path):
    good = tmp_path / "a.csv"
    good.write_text("frame,x,y\n0,1.5,2\n10,3,4\n")
    assert read_anchors(good).tolist() == [[0, 1.5, 2], [10, 3, 4]]
    bad = tmp_path / "b.csv"
    bad.write_text("0,1,x\n1,2,3\n")
    with pytest.raises(AlignmentError):
        read_anchors(bad)


@pytest.mark.slow
def test_a_map_on_shuffled_anchors_fails_its_self_check_and_is_not_written(built, clip, tmp_path, capsys):
    work, truth = built
    assert load_bundle(work / "map").stats["selfcheck"]["passed"]
    anchors = read_anchors(work / "anchors.csv")
    anchors[:, 1:3] = np.random.default_rng(1).permutation(anchors[:, 1:3])
    np.savetxt(tmp_path / "shuffled.csv", anchors, delimiter=",", fmt=["%d", "%.3f", "%.3f"], header="frame,x,y",
               comments="")
    capsys.readouterr()
    code = evac(["map", "build", "--footage", str(clip / "frames"), "--camera", str(clip / "camera.yaml"),
                 "--floorplan", str(bundled_path("small")), "--device-poses", str(clip / "device_poses.txt"),
                 "--anchors", str(tmp_path / "shuffled.csv"), "--out", str(tmp_path / "map"), "--conf", "fast"])
    err = capsys.readouterr().err
    assert code == 2 and "failed its self-check" in err and "anchors are up to" in err
    assert not (tmp_path / "map").exists()
    assert (tmp_path / "map-failed.png").stat().st_size > 10_000
    assert len(read_tum(tmp_path / "map-failed-keyframes.txt")) >= 8


@pytest.mark.slow
def test_localize_and_serve_refuse_a_bundle_that_did_not_pass(built, clip, tmp_path, capsys):
    import shutil

    from evac.mapping.selfcheck import MapCheckError
    from evac.server.config import ServerConfig
    from evac.server.launch import check_map

    work, _ = built
    failed = shutil.copytree(work / "map", tmp_path / "map")
    manifest = json.loads((failed / "manifest.json").read_text())
    manifest["stats"]["selfcheck"] = {"passed": False, "failures": ["the camera path crosses walls in 9% of its steps"]}
    (failed / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert evac(["localize", "--map", str(failed), "--footage", str(clip / "frames"), "--camera",
                 str(clip / "camera.yaml"), "--out", str(tmp_path / "traj.txt")]) == 2
    assert "did not pass its self-check: the camera path crosses walls" in capsys.readouterr().err
    with pytest.raises(MapCheckError, match="did not pass"):
        check_map(ServerConfig(floorplan=bundled_path("small"), map_dir=failed))
