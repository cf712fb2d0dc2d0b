"""``evac bench synth``: render time, ORB keypoints and verified matches of neighbouring frames.

Also the ORB helpers the tests use to check footage against the ground truth.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from evac.core.camera import Camera
from evac.core.geometry import epipolar_inliers
from evac.core.progress import progress_bar
from evac.floorplan.io import load
from evac.synth.building import build_building
from evac.synth.renderer import Renderer
from evac.synth.walk import WalkKind, make_walk


def gray(image: np.ndarray, *, jpeg_quality: int = 95) -> np.ndarray:
    """Grey image after the JPEG round trip the footage goes through."""
    _, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)


def orb_matches(a: np.ndarray, b: np.ndarray, *, features: int = 1500) -> tuple[np.ndarray, np.ndarray, int]:
    """Cross-checked ORB matches between grey images.

    Returns:
        (pa, pb, keypoints): matched pixel positions (m, 2) in each image, keypoints found in ``a``.
    """
    orb = cv2.ORB_create(features)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    if da is None or db is None:
        return np.zeros((0, 2)), np.zeros((0, 2)), len(ka)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
    pa = np.array([ka[m.queryIdx].pt for m in matches]).reshape(-1, 2)
    pb = np.array([kb[m.trainIdx].pt for m in matches]).reshape(-1, 2)
    return pa, pb, len(ka)


def verified_count(pa: np.ndarray, pb: np.ndarray, *, threshold_px: float = 1.5) -> int:
    """Matches consistent with one fundamental matrix (:func:`evac.core.geometry.epipolar_inliers`)."""
    return int(epipolar_inliers(pa, pb, threshold_px=threshold_px).sum())


@dataclass(frozen=True)
class SynthBench:
    """Measured figures (medians over the frames)."""

    floorplan: str
    frames: int
    ms_per_frame_median: float
    cpu_ms_per_frame_median: float
    orb_keypoints_median: float
    verified_matches_neighbours_median: float
    load_average_1min: float


def bench(floorplan_yaml: str | Path, *, frames: int = 60, seed: int = 0, fps: float = 10.0,
          progress: bool = True) -> SynthBench:
    """Render ``frames`` consecutive frames of the mapping walk at 640x480 / 65 deg and measure them.

    Neighbouring frames are consecutive frames at ``fps``; ORB extracts up to 1500 keypoints.
    """
    building = build_building(load(floorplan_yaml), seed=seed)
    renderer = Renderer(building, Camera.from_hfov(640, 480, 65.0), seed=seed)
    walk = make_walk(building, WalkKind.MAPPING, fps=fps, seed=seed, seconds=frames / fps)
    renderer.render(walk.poses[0])  # warm-up: pictures of the first wall items
    wall, cpu, keypoints, verified = [], [], [], []
    previous = None
    for pose in progress_bar(walk.poses[:frames], show=progress, desc="bench", unit="frame"):
        started, started_cpu = time.perf_counter(), time.process_time()
        image = renderer.render(pose).image
        wall.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
        current = gray(image)
        if previous is not None:
            pa, pb, count = orb_matches(previous, current)
            keypoints.append(count)
            verified.append(verified_count(pa, pb))
        previous = current
    return SynthBench(floorplan=str(floorplan_yaml), frames=len(wall),
                      ms_per_frame_median=float(np.median(wall) * 1000),
                      cpu_ms_per_frame_median=float(np.median(cpu) * 1000),
                      orb_keypoints_median=float(np.median(keypoints)),
                      verified_matches_neighbours_median=float(np.median(verified)),
                      load_average_1min=float(os.getloadavg()[0]))
