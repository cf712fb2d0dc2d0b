"""`evac map extend`: a map of the first part of a walk, extended with the rest (its own device frame),
places the new keyframes where they were and localizes views of both parts; bad walks are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.cli import main as evac
from evac.core.camera import read_camera
from evac.core.trajectory import Trajectory, read_tum, write_tum
from evac.floorplan.bundled import path as bundled_path
from evac.mapping.bundle import load_bundle, read_manifest
from evac.synth.footage import cached_walk

from truth import assert_poses_close

pytestmark = pytest.mark.slow

CLIP = {"walk": "mapping", "seconds": 40.0, "fps": 2.5, "seed": 3, "width": 480, "height": 360}
SPLIT = (0, 60), (50, 100)
"""Frames of the first part and of the second (4 s shared: where the second part starts from)."""


def _part(clip, folder, frames: range, *, truth: Trajectory, device_from_world: np.ndarray | None = None):
    """A footage folder of some of the clip's frames (rgb.txt) and its device poses."""
    folder.mkdir(parents=True)
    images = sorted((clip / "frames").iterdir())
    (folder / "rgb.txt").write_text("".join(f"{truth.timestamps[i]:.6f} {images[i]}\n" for i in frames))
    poses = truth.poses[list(frames)]
    if device_from_world is not None:
        poses = device_from_world @ poses
    write_tum(folder / "poses.txt", Trajectory(timestamps=truth.timestamps[list(frames)], poses=poses))
    return folder


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    clip = cached_walk(bundled_path("small"), progress=False, **CLIP)
    truth = read_tum(clip / "groundtruth.txt")
    work = tmp_path_factory.mktemp("extend")
    other = np.eye(4)  # the second walk's device frame: turned 30 deg and 5 m away from the floorplan's
    other[:3, :3], other[:3, 3] = Rotation.from_euler("z", 30, degrees=True).as_matrix(), [5.0, -2.0, 0.0]
    first = _part(clip, work / "first", range(*SPLIT[0]), truth=truth)
    second = _part(clip, work / "second", range(*SPLIT[1]), truth=truth, device_from_world=other)
    assert evac(["map", "build", "--footage", str(first), "--camera", str(clip / "camera.yaml"), "--floorplan",
                 str(bundled_path("small")), "--device-poses", str(first / "poses.txt"), "--out", str(work / "map"),
                 "--no-plot", "--quiet"]) == 0
    return clip, truth, work, second


def test_the_second_part_is_placed_where_it_was_and_written_as_a_new_revision(parts, capsys):
    clip, truth, work, second = parts
    before = load_bundle(work / "map")
    capsys.readouterr()
    assert evac(["map", "extend", "--map", str(work / "map"), "--footage", str(second), "--camera",
                 str(clip / "camera.yaml"), "--floorplan", str(bundled_path("small")), "--device-poses",
                 str(second / "poses.txt"), "--out", str(work / "extended"), "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    after = load_bundle(work / "extended")
    assert summary["revision"] == 2 and read_manifest(work / "extended")["build"]["revision"] == 2
    assert after.num_keyframes == before.num_keyframes + summary["keyframes_added"] > before.num_keyframes
    assert after.num_points > before.num_points and summary["observations_added"] > 100
    assert summary["shared_views"] >= 5 and after.stats["selfcheck"]["passed"]
    new = slice(before.num_keyframes, after.num_keyframes)
    found, true_poses = truth.at(after.keyframe_timestamps[new])
    assert found.all()
    assert_poses_close(after.keyframe_poses[new], true_poses, translation_m=0.05, rotation_deg=1.0, statistic="median")
    assert np.array_equal(after.keyframe_poses[:before.num_keyframes], before.keyframe_poses)  # the old map kept
    new_keyframes = np.unique(after.covisibility[:, :2])
    assert (new_keyframes >= before.num_keyframes).any() and (after.covisibility[:, 0] < before.num_keyframes).any()
    assert len(after.keyframe_database().words_shared(after.keyframe_bow(new.start))[0]) > 0


def test_views_of_both_parts_are_localized_in_the_extended_map(parts):
    from evac.localize.localizer import Localizer
    from evac.mapping.frames import open_footage

    clip, truth, work, _ = parts
    camera = read_camera(clip / "camera.yaml")
    frames = open_footage(clip / "frames")
    images = {i: image for i, _, image in frames.frames()}
    localizers = {name: Localizer(work / name) for name in ("map", "extended")}
    held_out = {"first": range(1, 50, 4), "second": range(61, 100, 4)}  # odd frames: rarely keyframes
    right = {}
    for name, localizer in localizers.items():
        for part, indices in held_out.items():
            hits = 0
            for i in indices:
                result = localizer.localize(images[i], camera)
                if result.success:
                    error = np.linalg.norm(result.pose[:3, 3] - truth.poses[i, :3, 3])
                    hits += error <= 0.25
                    assert error <= 1.0, (name, part, i, error)  # no false positives
            right[name, part] = hits / len(indices)
    assert right["extended", "first"] >= 0.8 and right["extended", "second"] >= 0.8, right
    assert right["extended", "second"] >= right["map", "second"] + 0.3, right


def test_a_walk_that_shares_no_view_or_another_floor_is_refused(parts, tmp_path, capsys):
    import cv2

    from evac import floorplan
    from evac.floorplan.generate import generate
    from evac.synth import Renderer, build_building

    clip, truth, work, second = parts
    camera = read_camera(clip / "camera.yaml")
    elsewhere = tmp_path / "elsewhere"  # the same poses in another building's paint: nothing in common
    elsewhere.mkdir()
    renderer = Renderer(build_building(floorplan.load(bundled_path("small")), seed=17), camera, seed=17)
    lines = []
    for i in range(*SPLIT[1], 3):
        cv2.imwrite(str(elsewhere / f"{i:06d}.png"), renderer.render(truth.poses[i]).image)
        lines.append(f"{truth.timestamps[i]:.6f} {elsewhere / f'{i:06d}.png'}\n")
    (elsewhere / "rgb.txt").write_text("".join(lines))
    base = ["map", "extend", "--map", str(work / "map"), "--camera", str(clip / "camera.yaml"), "--device-poses",
            str(second / "poses.txt"), "--out", str(tmp_path / "out"), "--quiet"]
    capsys.readouterr()
    assert evac(base + ["--footage", str(elsewhere), "--floorplan", str(bundled_path("small"))]) == 2
    assert "shares too few views with the map" in capsys.readouterr().err
    other = floorplan.save(generate("office", 0), tmp_path / "office" / "map.yaml")
    assert evac(base + ["--footage", str(second), "--floorplan", str(other)]) == 2
    assert "floorplan" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
