"""Map-point fusion on a synthetic wall with known truth: split points merge, views are added, look-alikes are not."""

from __future__ import annotations

import numpy as np

from evac.core.camera import Camera
from evac.core.geometry import project
from evac.mapping.features import OrbConfig
from evac.mapping.fusion import FusionConfig, fuse
from evac.mapping.triangulation import PointCloud, world_to_camera

CAMERA = Camera(width=640, height=480, fx=500.0, fy=500.0, cx=320.0, cy=240.0)


def _looking_north(x: float) -> np.ndarray:
    """Camera-to-world pose at (x, 0, 1.5) looking along +y (OpenCV axes: x right, y down, z forward)."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    pose[:3, 3] = (x, 0.0, 1.5)
    return pose


def _scene(rng: np.random.Generator):
    """Eight keyframes along x facing a wall of 150 points; each keyframe holds every point's projection
    (descriptor = the point's with 3 bits flipped) plus 40 look-alikes (copies of point descriptors 30-60 px
    from that point) and 40 random features. Returns (truth point id per feature, features..., poses)."""
    points = np.stack([rng.uniform(-1.5, 1.5, 150), np.full(150, 5.0), rng.uniform(0.5, 2.5, 150)], axis=1)
    point_descriptors = rng.integers(0, 256, (150, 32), dtype=np.uint8)
    poses = np.stack([_looking_north(x) for x in np.linspace(-1.0, 1.0, 8)])
    xy, descriptors, truth, offsets = [], [], [], [0]
    for pose in poses:
        pixels, _ = project(CAMERA, world_to_camera(pose[None])[0], points)
        look_alike = rng.choice(150, 40, replace=False)
        angle = rng.uniform(0, 2 * np.pi, 40)
        shifted = pixels[look_alike] + rng.uniform(30, 60, 40)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        random_xy = rng.uniform((0, 0), (640, 480), (40, 2))
        xy.append(np.concatenate([pixels + rng.normal(0, 0.3, pixels.shape), shifted, random_xy]))
        flipped = point_descriptors ^ (np.uint8(1) << rng.integers(0, 8, (150, 32), dtype=np.uint8)) * \
            (rng.random((150, 32)) < 3 / 32)
        descriptors.append(np.concatenate([flipped.astype(np.uint8), point_descriptors[look_alike],
                                           rng.integers(0, 256, (40, 32), dtype=np.uint8)]))
        truth.append(np.concatenate([np.arange(150), np.full(80, -1)]))
        offsets.append(offsets[-1] + 230)
    return (np.concatenate(truth), np.concatenate(xy), np.zeros(len(truth) * 230, dtype=np.int8),
            np.concatenate(descriptors), np.array(offsets), poses, points)


def test_fusion_merges_split_points_and_adds_views_without_taking_look_alikes():
    rng = np.random.default_rng(3)
    truth, xy, octave, descriptors, offsets, poses, points = _scene(rng)
    # each wall point starts as two points: one seen by keyframes 0-1, one by keyframes 6-7
    first, last = [0, 1], [6, 7]
    obs_point = np.concatenate([np.repeat(np.arange(150), 2), np.repeat(np.arange(150, 300), 2)])
    obs_feature = np.concatenate([np.stack([offsets[k] + np.arange(150) for k in first], 1).ravel(),
                                  np.stack([offsets[k] + np.arange(150) for k in last], 1).ravel()])
    xyz = np.concatenate([points, points]) + rng.normal(0, 0.01, (300, 3))
    cloud = PointCloud(xyz=xyz, obs_point=obs_point, obs_feature=obs_feature)

    tracks, stats = fuse(cloud, xy, octave, descriptors, offsets, poses, np.arange(8), CAMERA, OrbConfig(),
                         FusionConfig(radius_m=3.0), progress=False)

    assert tracks.count == 150 and stats.merged == 150
    members = truth[tracks.feature]
    assert (members >= 0).all(), "a look-alike or random feature was taken"
    for track in range(tracks.count):
        assert len(np.unique(members[tracks.track == track])) == 1
    assert np.bincount(tracks.track).min() == 8  # every keyframe sees every point
    assert stats.views_before == 2.0 and stats.views_after == 8.0


def test_fusion_leaves_far_keyframes_alone():
    rng = np.random.default_rng(4)
    truth, xy, octave, descriptors, offsets, poses, points = _scene(rng)
    obs_point = np.repeat(np.arange(150), 2)
    obs_feature = np.stack([offsets[k] + np.arange(150) for k in (0, 1)], 1).ravel()
    cloud = PointCloud(xyz=points.copy(), obs_point=obs_point, obs_feature=obs_feature)
    # the keyframes are 0.29 m apart: within 0.2 m no keyframe is near another, so nothing changes
    tracks, stats = fuse(cloud, xy, octave, descriptors, offsets, poses, np.arange(8), CAMERA, OrbConfig(),
                         FusionConfig(radius_m=0.2), progress=False)
    assert tracks.count == 150 and stats.added == 0 and stats.merged == 0
    np.testing.assert_array_equal(tracks.feature, obs_feature)
