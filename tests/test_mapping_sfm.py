"""Structure from motion from scratch: synthetic footage without device poses -> `evac map build` -> ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from evac.cli import main as evac
from evac.core.trajectory import read_tum
from evac.floorplan.bundled import path as bundled_path
from evac.mapping.bundle import load_bundle
from evac.mapping.alignment import consistent_anchors
from evac.mapping.sfm import position_outliers
from evac.synth.footage import cached_walk

from evac.mapping.alignment import write_anchors
from truth import assert_poses_close, surface_distance

CLIP = {"walk": "mapping", "seconds": 30.0, "fps": 5.0, "seed": 3, "width": 480, "height": 360}


@pytest.fixture(scope="module")
def sfm_map(tmp_path_factory):
    """A map of the small floor built without device poses, anchors from ground truth every 3 s."""
    clip = cached_walk(bundled_path("small"), progress=False, **CLIP)
    work = tmp_path_factory.mktemp("sfm")
    truth = read_tum(clip / "groundtruth.txt")
    write_anchors(truth, work / "anchors.csv", every=int(3 * CLIP["fps"]))
    code = evac(["map", "build", "--footage", str(clip / "frames"), "--camera", str(clip / "camera.yaml"),
                 "--floorplan", str(bundled_path("small")), "--anchors", str(work / "anchors.csv"),
                 "--out", str(work / "map")])
    assert code == 0
    return work / "map", truth


@pytest.mark.slow
def test_sfm_registers_one_model_and_aligns(sfm_map, small_plan):
    path, truth = sfm_map
    bundle = load_bundle(path, floorplan=small_plan)
    models = bundle.stats["sfm_models"]
    assert models == [bundle.stats["keyframes_selected"]]  # every keyframe in one model (measured: 45 of 45)
    assert bundle.num_keyframes >= 0.8 * models[0]  # a few flung-off turning keyframes dropped (measured 39)
    found, true_poses = truth.at(bundle.keyframe_timestamps)
    assert found.all()
    assert_poses_close(bundle.keyframe_poses, true_poses, translation_m=0.08, rotation_deg=3.0,
                       statistic="median")  # measured 6.0 cm, 1.5 deg
    distance = surface_distance(small_plan, bundle.points_xyz)
    assert bundle.num_points > 1000 and np.median(distance) < 0.10  # measured 6.2 cm
    assert bundle.alignment["method"].startswith("anchor-warp")


def test_position_outliers_catch_a_flung_off_group():
    walk = np.column_stack([np.linspace(0, 20, 40), np.sin(np.linspace(0, 3, 40)), np.full(40, 1.6)])
    walk[12:15] += [0.0, 12.0, 0.0]  # three turning keyframes placed 12 m off
    walk[30] += [3.0, 0.0, 0.0]
    flagged = position_outliers(walk)
    assert np.flatnonzero(flagged).tolist() == [12, 13, 14, 30]


def test_consistent_anchors_leave_out_one_on_a_broken_stretch():
    times = np.linspace(0, 60, 13)
    truth = np.column_stack([np.cos(times / 10) * 20, np.sin(times / 7) * 10])
    source = np.column_stack([0.4 * truth + [3.0, -1.0], np.full(len(times), 0.6)])  # SfM: scaled and shifted
    source[6, :2] += [1.2, 0.0]  # this anchor's trajectory position is 3 m off (in plan units)
    agree = consistent_anchors(times, source, truth)
    assert np.flatnonzero(~agree).tolist() == [6]
