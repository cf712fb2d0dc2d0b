"""Accuracy report of a localized trajectory against ground truth (the ``evac localize --report`` JSON).

Thresholds are those of the visual localization benchmarks (visuallocalization.net, hloc): camera-centre
distance and rotation angle. Fractions are over ALL frames of the footage, so failed frames count
against the figures; a false positive is a frame reported localized outside (1 m, 10 deg): more than 1 m off,
or turned more than 10 deg (a pose facing the wrong way sends its user the wrong way).

:func:`funnel` explains the frames that were not localized right: the relocalization stage that lost
them (:class:`evac.localize.localizer.Stage`), and whether the map covers the spot and retrieval
proposed it at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.core.trajectory import Trajectory, pose_errors
from evac.localize.errors import LocalizeError

THRESHOLDS: tuple[tuple[float, float, str], ...] = (
    (0.25, 2.0, "within_0.25m_2deg"),
    (0.5, 5.0, "within_0.5m_5deg"),
    (5.0, 10.0, "within_5m_10deg"),
)
FALSE_POSITIVE_M = 1.0
FALSE_POSITIVE_DEG = 10.0
"""A localized frame further than this from the truth (m, or deg) is a false positive."""
COVERED_M = 1.5
COVERED_DEG = 45.0
"""A frame's spot is covered by the map when a keyframe lies this close (m) and looks this similar way
(deg between optical axes); a candidate keyframe this close is the right place."""
STAGE_NAMES = ("retrieval", "matching", "pnp", "inliers", "gates", "localized")
"""The funnel's stages, by :class:`evac.localize.localizer.Stage` value."""


@dataclass
class LocalizationReport:
    """The figures of one localization run."""

    frames: int
    localized: int
    within: dict[str, float]
    median_translation_m: float | None
    median_rotation_deg: float | None
    false_positive_rate: float
    ms_per_frame_median: float
    ms_per_frame_p95: float

    def to_json(self) -> dict:
        """The report with exactly the keys of issue 5."""
        return {"frames": self.frames, "localized": self.localized, **self.within,
                "median_translation_m": self.median_translation_m,
                "median_rotation_deg": self.median_rotation_deg,
                "false_positive_rate": self.false_positive_rate,
                "ms_per_frame_median": self.ms_per_frame_median, "ms_per_frame_p95": self.ms_per_frame_p95}


def evaluate(estimated: Trajectory, truth: Trajectory, *, frames: int, ms_per_frame: np.ndarray,
             tolerance_s: float = 1e-3) -> LocalizationReport:
    """Compare localized poses with ground truth.

    Arguments:
        estimated: the localized frames only (failed frames absent).
        truth: ground-truth poses, covering every localized timestamp.
        frames: number of frames in the footage (the denominator of every fraction).
        ms_per_frame: (frames,) processing time of each frame, failed ones included.
        tolerance_s: timestamp matching tolerance.

    Returns:
        The report. Raises LocalizeError when a localized timestamp has no ground truth.
    """
    if frames <= 0:
        raise LocalizeError("cannot evaluate an empty footage")
    found, truth_poses = truth.at(estimated.timestamps, tolerance=tolerance_s)
    if len(estimated) and not found.all():
        missing = estimated.timestamps[~found][0]
        raise LocalizeError(f"ground truth has no pose at timestamp {missing:.6f}")
    translation, rotation = (pose_errors(estimated.poses, truth_poses) if len(estimated)
                             else (np.zeros(0), np.zeros(0)))
    within = {key: float(np.sum((translation <= metres) & (rotation <= degrees)) / frames)
              for metres, degrees, key in THRESHOLDS}
    times = np.asarray(ms_per_frame, dtype=float)
    return LocalizationReport(
        frames=frames, localized=len(estimated), within=within,
        median_translation_m=float(np.median(translation)) if len(translation) else None,
        median_rotation_deg=float(np.median(rotation)) if len(rotation) else None,
        false_positive_rate=float(np.sum((translation > FALSE_POSITIVE_M) | (rotation > FALSE_POSITIVE_DEG))
                                  / frames),
        ms_per_frame_median=float(np.median(times)) if len(times) else 0.0,
        ms_per_frame_p95=float(np.percentile(times, 95)) if len(times) else 0.0)


def funnel(stages: np.ndarray, timestamps: np.ndarray, candidates: list[np.ndarray], estimated: Trajectory,
           truth: Trajectory, keyframe_poses: np.ndarray, *, tolerance_s: float = 1e-3) -> tuple[dict, list[dict]]:
    """Where the frames were lost: per stage, and for the frames not localized right, why.

    Arguments:
        stages: (frames,) how far each frame got (``Stage`` values).
        timestamps: (frames,) every frame's timestamp.
        candidates: per frame, the keyframes relocalization tried.
        estimated: the localized frames.
        truth: ground truth covering every frame.
        keyframe_poses: (K, 4, 4) the map's keyframes (camera-to-world).

    Returns:
        (summary, per-frame records). The summary has, as fractions of all frames, ``stage_<name>`` (the
        stage that lost the frame, or ``stage_localized``) and, of the frames not localized within
        0.25 m / 2 deg, ``uncovered`` (no keyframe near the true pose: the mapping walk never came
        near), ``retrieval_missed`` (covered, but no candidate near the true pose: retrieval proposed
        look-alikes only) and ``verification_missed`` (a candidate was near: matching, PnP or a gate lost it).
    """
    frames = len(stages)
    found, true_poses = truth.at(timestamps, tolerance=tolerance_s)
    if not found.all():
        raise LocalizeError(f"ground truth has no pose at timestamp {timestamps[~found][0]:.6f}")
    right = _localized_right(timestamps, estimated, true_poses, tolerance_s)
    near = _near_keyframes(true_poses, keyframe_poses)
    covered = near.any(axis=1)
    proposed = np.array([bool(near[i, c].any()) if len(c) else False for i, c in enumerate(candidates)])
    missed = ~right
    summary = {f"stage_{name}": float(np.mean(stages == value)) for value, name in enumerate(STAGE_NAMES)}
    summary |= {"not_right": float(missed.mean()),
                "uncovered": float(np.mean(missed & ~covered)),
                "retrieval_missed": float(np.mean(missed & covered & ~proposed)),
                "verification_missed": float(np.mean(missed & covered & proposed))}
    distance = np.linalg.norm(true_poses[:, None, :3, 3] - keyframe_poses[None, :, :3, 3], axis=2).min(axis=1)
    records = [{"timestamp": float(timestamps[i]), "stage": STAGE_NAMES[int(stages[i])], "right": bool(right[i]),
                "covered": bool(covered[i]), "candidate_near": bool(proposed[i]),
                "nearest_keyframe_m": round(float(distance[i]), 3),
                "true_xy": [round(float(v), 3) for v in true_poses[i, :2, 3]]} for i in range(frames)]
    return summary, records


def _localized_right(timestamps: np.ndarray, estimated: Trajectory, true_poses: np.ndarray,
                     tolerance_s: float) -> np.ndarray:
    """(frames,) True where the frame was localized within the first threshold."""
    metres, degrees, _ = THRESHOLDS[0]
    right = np.zeros(len(timestamps), dtype=bool)
    if len(estimated) == 0:
        return right
    index = np.searchsorted(estimated.timestamps, timestamps).clip(0, len(estimated) - 1)
    same = np.abs(estimated.timestamps[index] - timestamps) <= tolerance_s
    translation, rotation = pose_errors(estimated.poses[index[same]], true_poses[same])
    right[np.flatnonzero(same)] = (translation <= metres) & (rotation <= degrees)
    return right


def _near_keyframes(true_poses: np.ndarray, keyframe_poses: np.ndarray) -> np.ndarray:
    """(frames, K) True where a keyframe is within ``COVERED_M`` and ``COVERED_DEG`` of the true pose."""
    distance = np.linalg.norm(true_poses[:, None, :3, 3] - keyframe_poses[None, :, :3, 3], axis=2)
    cosine = np.einsum("fi,ki->fk", true_poses[:, :3, 2], keyframe_poses[:, :3, 2])
    return (distance <= COVERED_M) & (cosine >= np.cos(np.radians(COVERED_DEG)))
