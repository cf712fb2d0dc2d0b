"""Accuracy report of a localized trajectory against ground truth (the ``evac localize --report`` JSON).

Thresholds are those of the visual localization benchmarks (visuallocalization.net, hloc): camera-centre
distance and rotation angle. Fractions are over ALL frames of the footage, so failed frames count
against the figures; a false positive is a frame reported localized outside (1 m, 10 deg): more than 1 m off,
or turned more than 10 deg (a pose facing the wrong way sends its user the wrong way).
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
        false_positive_rate=float(np.sum((translation > FALSE_POSITIVE_M) | (rotation > FALSE_POSITIVE_DEG)) / frames),
        ms_per_frame_median=float(np.median(times)) if len(times) else 0.0,
        ms_per_frame_p95=float(np.percentile(times, 95)) if len(times) else 0.0)
