"""The per-frame funnel of ``evac localize --report``: which stage lost each frame, and whether the map
covered its spot and retrieval proposed it."""

from __future__ import annotations

import numpy as np
import pytest

from evac.core.trajectory import Trajectory
from evac.localize.evaluate import STAGE_NAMES, evaluate, funnel
from evac.localize.errors import LocalizeError
from evac.localize.localizer import Stage

LOOK_EAST = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)  # camera z (optical axis) -> world +x


def _pose(x: float, y: float, rotation: np.ndarray = LOOK_EAST) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, [x, y, 1.6]
    return pose


def test_every_frame_is_counted_once_by_stage_and_by_cause():
    stamps = np.arange(6) * 0.2
    truth = Trajectory(timestamps=stamps, poses=np.stack([_pose(float(i), 0.0) for i in range(6)]))
    keyframes = np.stack([_pose(0.0, 0.0), _pose(1.0, 0.0), _pose(2.0, 0.0), _pose(3.0, 0.0),
                          _pose(4.0, 0.0, LOOK_EAST @ np.diag([-1.0, 1.0, -1.0])),  # at frame 4, facing west
                          _pose(30.0, 0.0)])
    # frame 0 right; 1 localized 2 m off; 2 lost at PnP with its own keyframe proposed; 3 lost at retrieval
    # with only the far keyframe proposed; 4 lost, only the backwards keyframe proposed; 5 lost at the gates,
    # only a backwards keyframe within 1.5 m
    stages = np.array([Stage.LOCALIZED, Stage.LOCALIZED, Stage.PNP, Stage.MATCHING, Stage.MATCHING, Stage.GATES])
    candidates = [np.array([0]), np.array([1]), np.array([2, 5]), np.array([5]), np.array([4]), np.array([5])]
    estimated = Trajectory(timestamps=stamps[:2], poses=np.stack([_pose(0.05, 0.0), _pose(3.0, 0.0)]))
    summary, records = funnel(stages, stamps, candidates, estimated, truth, keyframes)
    assert summary["stage_localized"] == pytest.approx(2 / 6) and summary["stage_pnp"] == pytest.approx(1 / 6)
    assert summary["stage_matching"] == pytest.approx(2 / 6) and summary["stage_gates"] == pytest.approx(1 / 6)
    assert sum(summary[f"stage_{name}"] for name in STAGE_NAMES) == pytest.approx(1.0)
    assert summary["not_right"] == pytest.approx(5 / 6)
    assert summary["verification_missed"] == pytest.approx(2 / 6)  # frames 1 and 2: their keyframe was tried
    assert summary["retrieval_missed"] == pytest.approx(2 / 6)  # frames 3, 4: covered, the wrong ones proposed
    assert summary["uncovered"] == pytest.approx(1 / 6)  # frame 5: the keyframe 1 m away faces away
    assert [r["right"] for r in records] == [True, False, False, False, False, False]
    assert records[5]["nearest_keyframe_m"] == pytest.approx(1.0) and records[3]["stage"] == "matching"
    report = evaluate(estimated, truth, frames=6, ms_per_frame=np.ones(6))
    assert report.false_positive_rate == pytest.approx(1 / 6)


def test_a_rotation_above_10_degrees_is_a_false_positive():
    stamps = np.array([0.0])
    truth = Trajectory(timestamps=stamps, poses=_pose(0.0, 0.0)[None])
    turned = _pose(0.0, 0.0, LOOK_EAST @ np.array([[np.cos(0.2), 0, np.sin(0.2)], [0, 1, 0],
                                                   [-np.sin(0.2), 0, np.cos(0.2)]]))  # 11.5 deg about camera y
    assert evaluate(Trajectory(timestamps=stamps, poses=turned[None]), truth, frames=1,
                    ms_per_frame=np.ones(1)).false_positive_rate == 1.0


def test_frames_without_ground_truth_are_refused():
    truth = Trajectory(timestamps=np.array([0.0]), poses=_pose(0.0, 0.0)[None])
    with pytest.raises(LocalizeError, match="no pose at timestamp"):
        funnel(np.array([0, 0]), np.array([0.0, 5.0]), [np.zeros(0, int)] * 2, Trajectory(
            timestamps=np.zeros(0), poses=np.zeros((0, 4, 4))), truth, _pose(0.0, 0.0)[None])
