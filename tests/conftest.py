"""Shared fixtures: bundled floorplans, the paper's reference floor from ../shared, a rendered query walk,
a toy map bundle."""

from __future__ import annotations

from pathlib import Path

import pytest

from evac import floorplan
from evac.floorplan.bundled import path as bundled_path

QUERY_SECONDS = 3.0
"""Length of the small floor's short query walk (s)."""
QUERY_FPS = 5.0
"""Its frame rate."""
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_MAP = SHARED / "floorplans" / "paper_school" / "map.yaml"
REAL_MAP = SHARED / "real" / "bh_9f_real" / "bh_9f_real.yaml"
"""The paper authors' real ROS map (no licence: read from ../shared only, never copied)."""


@pytest.fixture(scope="session")
def small_plan() -> floorplan.Floorplan:
    """The bundled 24 m x 14 m test floor."""
    return floorplan.load(bundled_path("small"))


@pytest.fixture(scope="session")
def school_plan() -> floorplan.Floorplan:
    """The bundled 100 m x 100 m school floor."""
    return floorplan.load(bundled_path("school"))


@pytest.fixture(scope="session")
def paper_plan() -> floorplan.Floorplan:
    """The paper's own floor from ../shared; the test is skipped where it is absent."""
    if not PAPER_MAP.is_file():
        pytest.skip("../shared/floorplans/paper_school is not present")
    return floorplan.load(PAPER_MAP)


@pytest.fixture(scope="session")
def real_map() -> Path:
    """The authors' real ROS map YAML from ../shared; the test is skipped where it is absent."""
    if not REAL_MAP.is_file():
        pytest.skip("../shared/real/bh_9f_real is not present")
    return REAL_MAP


@pytest.fixture(scope="session")
def tum_office() -> Path:
    """The 21 real TUM fr3/long_office_household frames from ../shared; skipped where absent."""
    path = SHARED / "real" / "tum_fr3_long_office"
    if not (path / "rgb.txt").is_file():
        pytest.skip("../shared/real/tum_fr3_long_office is not present")
    return path


@pytest.fixture(scope="session")
def small_yaml() -> Path:
    """The bundled small floor's YAML."""
    return bundled_path("small")


@pytest.fixture(scope="session")
def query_footage(small_yaml) -> Path:
    """A short rendered query walk of the small floor (cached by synth)."""
    from evac.synth.footage import cached_walk

    return cached_walk(small_yaml, walk="query", seconds=QUERY_SECONDS, fps=QUERY_FPS, seed=11, progress=False)


@pytest.fixture()
def toy_bundle():
    """A tiny consistent map bundle (in memory): six keyframes looking at 200 random points in front of them."""
    import numpy as np

    from evac.core.camera import Camera
    from evac.mapping.bundle import MapBundle
    from evac.mapping.features import OrbConfig
    from evac.mapping.points import covisibility_edges, representative_descriptors, viewing_geometry
    from evac.mapping.vocabulary import Vocabulary

    rng = np.random.default_rng(5)
    camera = Camera.from_hfov(640, 480, 70)
    points = rng.uniform([-2, 3, 0], [2, 5, 2.5], (200, 3))
    poses, xy, octave, descriptors, feature_point = [], [], [], [], []
    point_desc = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    look = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float).T  # camera z -> world +y
    for i in range(6):
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = look, [i * 0.3 - 0.75, 0, 1.5]
        seen = rng.choice(200, 80, replace=False)
        local = (points[seen] - pose[:3, 3]) @ pose[:3, :3]
        xy.append((local[:, :2] / local[:, 2:] * camera.fx + [camera.cx, camera.cy]).astype(np.float32))
        octave.append(rng.integers(0, 3, 80).astype(np.int32))
        descriptors.append(point_desc[seen])
        feature_point.append(np.where(np.arange(80) < 70, seen, -1).astype(np.int64))
        poses.append(pose)
    descriptors = np.concatenate(descriptors)
    vocab = Vocabulary.train(descriptors, k=5, depth=2, seed=0)
    feature_point = np.concatenate(feature_point)
    offsets = np.arange(7) * 80
    feature_kf = np.repeat(np.arange(6), 80)
    obs = np.flatnonzero(feature_point >= 0)
    normals, ranges = viewing_geometry(points, feature_point[obs], feature_kf[obs], np.concatenate(octave)[obs],
                                       np.stack(poses)[:, :3, 3], scale_factor=1.2, nlevels=8)
    return MapBundle(
        camera=camera, orb=OrbConfig(), keyframe_poses=np.stack(poses), keyframe_timestamps=np.arange(6) * 0.5,
        keyframe_offsets=offsets, feature_xy=np.concatenate(xy), feature_octave=np.concatenate(octave),
        feature_angle=np.zeros(480, np.float32), feature_descriptors=descriptors, feature_point=feature_point,
        feature_word=vocab.words(descriptors), points_xyz=points,
        point_descriptors=representative_descriptors(200, feature_point[obs], obs, descriptors),
        point_normals=normals, point_distance_range=ranges,
        covisibility=covisibility_edges(feature_point[obs], feature_kf[obs]), vocabulary=vocab,
        floorplan_checksum="abc123", alignment={"method": "toy"},
        stats={"mean_reprojection_px": 0.0, "selfcheck": {"passed": True, "failures": []}})  # a toy, not checked
