"""End to end on rendered footage: a map built from a synthetic walk, held-out views localized.

The map comes from the mapping package's known-pose path (ground-truth poses of a short mapping
clip of the bundled ``small`` floor, the same clip the mapping tests render); the queries are views the map never saw
(other times, shifted sideways and turned), rendered with exact ground truth. Full-size figures on
whole query walks are in the README (``evac localize``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from evac.core.cache import cache_dir
from evac.core.camera import read_camera
from evac.core.trajectory import Trajectory, read_tum
from evac.floorplan.bundled import path as bundled_path
from evac.localize.evaluate import evaluate
from evac.localize.localizer import Localizer, Stage
from evac.localize.pose import pose_difference
from evac.localize.timing import StageTimer
from evac.localize.tracker import Tracker, TrackerConfig
from evac.synth.device import device_trajectory
from truth import assert_poses_close

pytestmark = pytest.mark.slow

MAPPING_CLIP = {"walk": "mapping", "seconds": 40.0, "fps": 2.5, "seed": 3, "scene_seed": 0, "width": 480, "height": 360}


def make_scene():
    """(localizer, renderer, mapping ground truth, camera); the map is cached between runs."""
    from evac.mapping.build import BuildConfig, main as build_map
    from evac.mapping.bundle import read_manifest
    from evac.synth import Renderer, build_building, cached_walk
    from evac import floorplan
    footage = cached_walk(bundled_path("small"), progress=False, **MAPPING_CLIP)
    map_dir = cache_dir("test-maps") / f"{footage.name}-known-poses"
    if not (map_dir / "manifest.json").is_file() or "selfcheck" not in read_manifest(map_dir).get("stats", {}):
        build_map(footage / "frames", footage / "camera.yaml", bundled_path("small"), map_dir,
                  device_poses=footage / "groundtruth.txt", config=BuildConfig(fps=MAPPING_CLIP["fps"]), plot=False,
                  progress=False)
    camera = read_camera(footage / "camera.yaml")
    scene = MAPPING_CLIP["scene_seed"]
    renderer = Renderer(build_building(floorplan.load(bundled_path("small")), seed=scene), camera, seed=scene)
    return Localizer(map_dir), renderer, read_tum(footage / "groundtruth.txt"), camera


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def held_out_poses(truth: Trajectory, count: int) -> np.ndarray:
    """Poses half-way between mapping frames, 15 cm to the side, turned 4 degrees and 5 cm lower."""
    rng = np.random.default_rng(5)
    index = np.sort(rng.choice(np.arange(2, len(truth) - 2), count, replace=False))
    poses = []
    for i in index:
        pose = truth.poses[i].copy()
        pose[:3, 3] = 0.5 * (truth.poses[i, :3, 3] + truth.poses[i + 1, :3, 3])
        pose[:3, 3] += pose[:3, 0] * 0.15 * rng.choice([-1, 1]) + np.array([0, 0, -0.05])
        pose[:3, :3] = Rotation.from_euler("z", 4 * rng.choice([-1, 1]), degrees=True).as_matrix() @ pose[:3, :3]
        poses.append(pose)
    return np.stack(poses)


def test_held_out_views_are_localized_accurately(scene):
    localizer, renderer, truth, camera = scene
    poses = held_out_poses(truth, 16)
    stamps, found, times = np.arange(len(poses), dtype=float), [], []
    for pose in poses:
        result = localizer.localize(renderer.render(pose).image, camera)
        times.append(sum(result.timings_ms.values()))
        found.append(result.pose if result.success else None)
    localized = [i for i, p in enumerate(found) if p is not None]
    estimated = Trajectory(timestamps=stamps[localized], poses=np.array([found[i] for i in localized]).reshape(-1, 4, 4))
    report = evaluate(estimated, Trajectory(timestamps=stamps, poses=poses), frames=len(poses),
                      ms_per_frame=np.array(times)).to_json()
    assert report["within_0.25m_2deg"] >= 0.7, report
    assert report["false_positive_rate"] == 0.0, report
    assert report["median_translation_m"] < 0.1 and report["median_rotation_deg"] < 1.0, report


def stream_poses(truth: Trajectory, *, start: float, seconds: float, fps: float) -> np.ndarray:
    """The recorded walk resampled as a headset stream (position lerp, rotation slerp)."""
    times = start + np.arange(int(seconds * fps)) / fps
    rotations = Slerp(truth.timestamps, Rotation.from_matrix(truth.poses[:, :3, :3]))(times).as_matrix()
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = np.stack([np.interp(times, truth.timestamps, truth.poses[:, axis, 3]) for axis in range(3)], 1)
    return poses


def test_tracker_follows_the_mapping_clip_views(scene):
    localizer, renderer, truth, camera = scene
    tracker = Tracker(localizer)
    # a walking stretch of the room loop (the clip opens with a look out of the exit door,
    # which shows nothing to track)
    poses = stream_poses(truth, start=truth.timestamps[61], seconds=1.6, fps=10.0)
    poses[:, :3, 3] += poses[:, :3, 0] * 0.1  # 10 cm to the right of the recorded path
    localized = tracked = 0
    for pose in poses:
        result = tracker.track(renderer.render(pose).image, camera)
        if result.success:
            assert np.linalg.norm(result.pose[:3, 3] - pose[:3, 3]) < 0.25  # never a wrong pose
            localized += 1
            tracked += "motion" in result.timings_ms and "candidates" not in result.timings_ms
    assert localized >= len(poses) - 2 and tracked >= len(poses) - 3


def smeared_view(renderer, pose: np.ndarray, *, turn_deg: float, samples: int = 12) -> np.ndarray:
    """A head-turn motion-blurred, noisy view: renders over ``turn_deg`` of yaw about ``pose`` averaged."""
    from evac.synth.effects import sensor_noise
    from evac.synth.renderer import to_bgr8

    views = []
    for angle in np.linspace(-turn_deg / 2, turn_deg / 2, samples):
        turned = pose.copy()
        turned[:3, :3] = pose[:3, :3] @ Rotation.from_euler("y", angle, degrees=True).as_matrix()
        views.append(renderer.render(turned).linear)
    return to_bgr8(sensor_noise(np.mean(views, axis=0), seed=0, frame=0))


def test_tracker_keeps_motion_blurred_frames_with_their_prior(scene):
    """Eight head-turn smears, each after 0.5 s of sharp tracked frames: the tracker keeps at least a quarter
    of them right by its motion model (their dense features), and none it keeps is off by 0.5 m / 5 deg
    (on this clip 3 of 8 are right both with and without map-point fusion)."""
    localizer, renderer, truth, camera = scene
    kept, right = 0, 0
    for start in (10, 20, 40, 50, 61, 70, 80, 90):
        poses = stream_poses(truth, start=truth.timestamps[start], seconds=0.6, fps=10.0)
        tracker = Tracker(localizer)
        for pose in poses[:-1]:
            assert tracker.track(renderer.render(pose).image, camera).success
        blurred = smeared_view(renderer, poses[-1], turn_deg=4.0)  # a 26 px smear at this focal length
        # the map's FAST threshold finds too few corners: the dense features describe the frame
        assert localizer.query_frame(blurred, camera, timer=StageTimer()).dense
        result = tracker.track(blurred, camera)
        if not result.success:
            continue
        kept += 1
        assert "motion" in result.timings_ms
        step, turn = pose_difference(np.linalg.inv(result.pose), np.linalg.inv(poses[-1]))
        assert step <= 0.5 and turn <= 5.0, (start, step, turn)
        right += step <= 0.25 and turn <= 2.0
    assert right >= 2 and kept >= 4, (right, kept)


def test_tracker_places_unmapped_views_by_the_device_odometry(scene):
    """Five sharp frames, then five blank ones (a view the map never saw): with the device's own (drifting)
    poses the blank frames are placed by its odometry from the last fix, as long as that fix is recent;
    without them they are lost."""
    localizer, renderer, truth, camera = scene
    poses = stream_poses(truth, start=truth.timestamps[61], seconds=2.0, fps=5.0)
    stamps = np.arange(len(poses)) / 5.0
    device = device_trajectory(Trajectory(timestamps=stamps, poses=poses), seed=1).poses
    images = [renderer.render(pose).image for pose in poses[:5]]
    images += [np.full_like(images[0], 128)] * 5

    def run(tracker: Tracker, device_poses) -> list:
        return [tracker.track(image, camera, dt_s=None if i == 0 else 0.2,
                              device_pose=None if device_poses is None else device_poses[i])
                for i, image in enumerate(images)]

    placed = run(Tracker(localizer), device)
    assert all(r.success and not r.odometry for r in placed[:5])
    assert all(r.success and r.odometry and r.inliers == 0 for r in placed[5:])
    assert_poses_close(np.stack([r.pose for r in placed]), poses, translation_m=0.05, rotation_deg=1.0)
    assert not any(r.success for r in run(Tracker(localizer), None)[5:])
    recent = run(Tracker(localizer, config=TrackerConfig(odometry_s=0.5)), device)
    assert [r.success for r in recent[5:]] == [True, True, False, False, False]


def test_frames_from_elsewhere_are_rejected(scene):
    localizer, _, truth, camera = scene
    from evac.synth import Renderer, build_building
    from evac import floorplan
    rng = np.random.default_rng(0)
    other = Renderer(build_building(floorplan.load(bundled_path("small")), seed=17), camera, seed=17)
    repainted = other.render(truth.poses[len(truth) // 2]).image  # same walls, another building's surfaces
    images = [np.full((camera.height, camera.width), 128, np.uint8),
              rng.integers(0, 256, (camera.height, camera.width), dtype=np.uint8), repainted]
    for image in images:
        result = localizer.localize(image, camera)
        assert not result.success and result.pose is None
        assert result.stage < Stage.LOCALIZED  # the funnel names the stage that refused it


QUERY_WALK = {"walk": "query", "seconds": 10.0, "fps": 10.0, "seed": 21, "scene_seed": 0, "width": 480, "height": 360}
"""A held-out evacuee walk (its own seed: start, pace, head motion) out of the clip's room, towards the exit.

Its last 2 s, the approach to the exit, are left out: the 40 s clip sees the exit end only while turning
on the spot at its start (no parallax, so no map points); the whole mapping walk sidesteps there at its end.
"""


def localize_walk(localizer: Localizer, footage, *, mode) -> dict:
    from evac.localize.run import localize_footage
    from evac.mapping.frames import open_footage

    run = localize_footage(localizer, open_footage(footage / "frames"), read_camera(footage / "camera.yaml"),
                           mode=mode, progress=False)
    return evaluate(run.trajectory, read_tum(footage / "groundtruth.txt"), frames=run.frames,
                    ms_per_frame=run.ms_per_frame).to_json()


def test_held_out_query_walk_meets_the_accuracy_targets(scene):
    from evac.localize.run import LocalizeMode
    from evac.synth import cached_walk

    localizer = scene[0]
    footage = cached_walk(bundled_path("small"), progress=False, **QUERY_WALK)
    track = localize_walk(localizer, footage, mode=LocalizeMode.TRACK)
    assert track["within_0.25m_2deg"] >= 0.99 and track["false_positive_rate"] == 0.0, track
    single = localize_walk(localizer, footage, mode=LocalizeMode.RELOCALIZE)
    assert single["within_0.25m_2deg"] >= 0.95 and single["false_positive_rate"] == 0.0, single
