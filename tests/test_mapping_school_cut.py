"""A cut of the whole-school mapping walk (its first minute, by the protocol's 2.5 frames/s, device poses and an
anchor every 10 s) builds a map that passes its self-check, with keyframes within 5 cm of the truth and matching
that grows with the keyframes, not with their pairs."""

from __future__ import annotations

import json

import pytest

from evac.cli import main as evac
from evac.core.trajectory import read_tum
from evac.floorplan.bundled import path as bundled_path
from evac.mapping.alignment import write_anchors
from evac.mapping.build import BuildConfig
from evac.mapping.bundle import load_bundle
from evac.synth.footage import cached_walk

from truth import assert_poses_close

CUT = {"walk": "mapping", "seconds": 60.0, "fps": 2.5, "seed": 0}
"""The first minute of the walk `evac synth --walk mapping --fps 2.5` renders for the whole school."""


@pytest.mark.slow
def test_a_cut_of_the_whole_school_walk_maps_within_5_cm(tmp_path, capsys, school_plan):
    footage = cached_walk(bundled_path("school"), progress=False, **CUT)
    truth = read_tum(footage / "groundtruth.txt")
    anchors = write_anchors(truth, tmp_path / "anchors.csv", every=int(10 * CUT["fps"]))
    code = evac(["map", "build", "--footage", str(footage / "frames"), "--camera", str(footage / "camera.yaml"),
                 "--floorplan", str(bundled_path("school")), "--device-poses", str(footage / "device_poses.txt"),
                 "--anchors", str(anchors), "--out", str(tmp_path / "map"), "--json", "--quiet", "--no-plot"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["selfcheck"]["passed"]
    bundle = load_bundle(tmp_path / "map", floorplan=school_plan)
    found, true_poses = truth.at(bundle.keyframe_timestamps)
    assert found.all() and bundle.num_keyframes >= 40
    assert_poses_close(bundle.keyframe_poses, true_poses, translation_m=0.05, rotation_deg=1.0, statistic="median")
    pairs = BuildConfig().pairs
    assert bundle.stats["keyframe_pairs"] <= (pairs.window + pairs.retrieved) * bundle.num_keyframes
