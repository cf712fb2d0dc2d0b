"""PnP + motion-only refinement, device-frame alignment and the evaluation report, on known truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evac.core.camera import Camera
from evac.core.trajectory import Trajectory
from evac.core.geometry import Similarity, umeyama
from evac.localize.alignment import DeviceAlignmentConfig, DeviceFrameAlignment, fit_alignment
from evac.core.errors import AlignmentError
from evac.localize.errors import LocalizeError
from evac.localize.evaluate import evaluate
from evac.core.geometry import project
from evac.localize.pose import (PnPConfig, estimate_pose, pose_information, refine_pose, spatial_support,
                                standard_deviations)
from truth import assert_poses_close

CAMERA = Camera.from_hfov(640, 480, 70.0)


def random_pose(rng: np.random.Generator, *, spread: float = 2.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    pose[:3, 3] = rng.uniform(-spread, spread, size=3)
    return pose


def scene(rng: np.random.Generator, *, count: int = 300, outliers: int = 90, noise_px: float = 0.5):
    """Correspondences seen by a known camera: noisy inliers, then gross outliers."""
    cam_from_world = random_pose(rng)
    depth = rng.uniform(2.0, 12.0, count)
    pixels = np.column_stack([rng.uniform(0, 640, count), rng.uniform(0, 480, count)])
    rays = np.column_stack([(pixels[:, 0] - CAMERA.cx) / CAMERA.fx, (pixels[:, 1] - CAMERA.cy) / CAMERA.fy,
                            np.ones(count)]) * depth[:, None]
    world_from_cam = np.linalg.inv(cam_from_world)
    points3d = rays @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
    octaves = rng.integers(0, 8, count)
    observed = pixels + rng.normal(scale=noise_px, size=pixels.shape) * 1.2 ** octaves[:, None]
    observed[:outliers] = np.column_stack([rng.uniform(0, 640, outliers), rng.uniform(0, 480, outliers)])
    return cam_from_world, observed, points3d, octaves


def test_projection_matches_pinhole():
    uv, depth = project(CAMERA, np.eye(4), np.array([[1.0, -0.5, 4.0]]))
    assert depth[0] == 4.0
    assert uv[0] == pytest.approx([CAMERA.fx / 4 + CAMERA.cx, -CAMERA.fy / 8 + CAMERA.cy])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pnp_and_refinement_recover_pose_and_reject_outliers(seed):
    rng = np.random.default_rng(seed)
    truth, points2d, points3d, octaves = scene(rng)
    estimate = estimate_pose(points2d, points3d, CAMERA)
    assert estimate is not None
    refined = refine_pose(estimate.cam_from_world, points2d, points3d, octaves, CAMERA)
    assert_poses_close(np.linalg.inv(refined.cam_from_world), np.linalg.inv(truth), translation_m=0.02, rotation_deg=0.1)
    outlier_flags = refined.inliers[:90]
    assert outlier_flags.sum() <= 3  # random pixels rarely land within chi2 of their point
    assert refined.inliers[90:].mean() > 0.9  # chi2 95% test keeps ~95% of true inliers


def test_refinement_recovers_from_perturbed_start():
    rng = np.random.default_rng(5)
    truth, points2d, points3d, octaves = scene(rng, outliers=30)
    start = truth.copy()
    start[:3, :3] = Rotation.from_rotvec([0.01, -0.01, 0.005]).as_matrix() @ start[:3, :3]
    start[:3, 3] += [0.03, -0.02, 0.02]
    refined = refine_pose(start, points2d, points3d, octaves, CAMERA, config=PnPConfig(refine_rounds=4))
    assert_poses_close(np.linalg.inv(refined.cam_from_world), np.linalg.inv(truth), translation_m=0.02)
    assert refined.num_inliers > 240


def test_pnp_gives_up_with_too_few_points():
    rng = np.random.default_rng(3)
    _, points2d, points3d, _ = scene(rng, count=3, outliers=0)
    assert estimate_pose(points2d, points3d, CAMERA) is None


def known_transform(*, scale: float = 1.0) -> Similarity:
    return Similarity(scale=scale, rotation=Rotation.from_euler("zyx", [40, 5, -3], degrees=True).as_matrix(),
                      translation=np.array([12.0, -4.0, 1.5]))


def device_walk(rng: np.random.Generator, count: int) -> np.ndarray:
    poses = np.stack([random_pose(rng, spread=6.0) for _ in range(count)])
    return poses


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_exact(with_scale):
    rng = np.random.default_rng(0)
    transform = known_transform(scale=1.7 if with_scale else 1.0)
    source = rng.normal(size=(20, 3))
    fitted = umeyama(source, transform.apply_points(source), with_scale=with_scale)
    assert fitted.scale == pytest.approx(transform.scale)
    assert np.allclose(fitted.rotation, transform.rotation) and np.allclose(fitted.translation, transform.translation)


def test_alignment_robust_to_noise_and_outliers():
    rng = np.random.default_rng(1)
    transform = known_transform()
    device = device_walk(rng, 100)
    floor = np.stack([transform.apply_pose(p) for p in device])
    floor[:, :3, 3] += rng.normal(scale=0.03, size=(100, 3))
    floor[:20, :3, 3] += rng.uniform(2.0, 10.0, size=(20, 3))  # wrong localizations
    fit = fit_alignment(device, floor)
    assert not fit.inliers[:20].any() and fit.inliers[20:].mean() > 0.95
    assert np.allclose(fit.transform.translation, transform.translation, atol=0.05)
    assert np.degrees(np.arccos((np.trace(fit.transform.rotation.T @ transform.rotation) - 1) / 2)) < 0.5
    assert fit.rms_m < 0.08


def test_alignment_of_straight_corridor_walk_uses_orientations():
    rng = np.random.default_rng(2)
    transform = known_transform()
    device = device_walk(rng, 30)
    device[:, :3, 3] = np.outer(np.linspace(0, 20, 30), [1.0, 0.2, 0.0])  # collinear positions
    floor = np.stack([transform.apply_pose(p) for p in device])
    fit = fit_alignment(device, floor)
    assert np.allclose(fit.transform.rotation, transform.rotation, atol=1e-6)
    assert np.allclose(fit.transform.apply_pose(device[7]), floor[7], atol=1e-6)


def test_device_frame_alignment_keeps_updated_and_maps_pose_only_reports():
    rng = np.random.default_rng(4)
    alignment = DeviceFrameAlignment(config=DeviceAlignmentConfig(window=40))
    with pytest.raises(AlignmentError):
        alignment.to_floor(np.eye(4))
    first, drifted = known_transform(), Similarity(scale=1.0, rotation=known_transform().rotation,
                                                   translation=np.array([12.5, -4.0, 1.5]))
    for transform in (first, drifted):  # the device's frame drifts half a metre: the window follows it
        for pose in device_walk(rng, 60):
            alignment.add(pose, transform.apply_pose(pose))
    query = random_pose(rng)
    assert np.allclose(alignment.to_floor(query), drifted.apply_pose(query), atol=1e-6)


def test_alignment_needs_enough_pairs():
    with pytest.raises(AlignmentError):
        fit_alignment(np.stack([np.eye(4)] * 2), np.stack([np.eye(4)] * 2))


def trajectory(positions: np.ndarray, stamps: np.ndarray) -> Trajectory:
    poses = np.tile(np.eye(4), (len(positions), 1, 1))
    poses[:, :3, 3] = positions
    return Trajectory(timestamps=stamps, poses=poses)


def test_evaluation_report_counts_over_all_frames():
    stamps = np.arange(10) * 0.1
    truth = trajectory(np.zeros((10, 3)), stamps)
    offsets = np.array([0.1, 0.1, 0.3, 0.3, 2.0, 6.0, 0.0, 0.0])  # 8 localized, 2 failed
    estimated = trajectory(np.column_stack([offsets, np.zeros(8), np.zeros(8)]), stamps[:8])
    report = evaluate(estimated, truth, frames=10, ms_per_frame=np.arange(10.0)).to_json()
    turned = estimated.poses.copy()
    turned[6, :3, :3] = Rotation.from_euler("z", 12.0, degrees=True).as_matrix()  # on the spot, 12 deg off
    turned_report = evaluate(Trajectory(timestamps=stamps[:8], poses=turned), truth, frames=10,
                             ms_per_frame=np.arange(10.0)).to_json()
    assert turned_report["false_positive_rate"] == pytest.approx(0.3)  # outside (1 m, 10 deg) counts rotation
    assert list(report) == ["frames", "localized", "within_0.25m_2deg", "within_0.5m_5deg", "within_5m_10deg",
                            "median_translation_m", "median_rotation_deg", "false_positive_rate",
                            "ms_per_frame_median", "ms_per_frame_p95"]
    assert report["frames"] == 10 and report["localized"] == 8
    assert report["within_0.25m_2deg"] == pytest.approx(0.4)
    assert report["within_0.5m_5deg"] == pytest.approx(0.6)
    assert report["within_5m_10deg"] == pytest.approx(0.7)
    assert report["false_positive_rate"] == pytest.approx(0.2)
    assert report["median_translation_m"] == pytest.approx(0.2)
    assert report["ms_per_frame_median"] == pytest.approx(4.5)


def test_evaluation_refuses_missing_ground_truth():
    truth = trajectory(np.zeros((3, 3)), np.arange(3.0))
    with pytest.raises(LocalizeError):
        evaluate(trajectory(np.zeros((1, 3)), np.array([7.0])), truth, frames=3, ms_per_frame=np.ones(3))


def test_the_first_order_uncertainty_flags_a_small_planar_patch():
    rng = np.random.default_rng(8)
    truth, points2d, points3d, octaves = scene(rng, outliers=0)
    spread, _ = standard_deviations(pose_information(truth, points2d, points3d, octaves, CAMERA))
    centre = points2d.mean(axis=0)
    patch = np.linalg.norm(points2d - centre, axis=1) < 40  # the same points, seen only in a 80 px disc
    narrow, _ = standard_deviations(pose_information(truth, points2d[patch], points3d[patch], octaves[patch], CAMERA))
    assert spread < 0.02 and narrow > 5 * spread


def test_spatial_support_counts_spread_not_clusters():
    camera = Camera.from_hfov(640, 480, 65.0)
    rng = np.random.default_rng(0)
    spread = rng.uniform([0, 0], [640, 480], size=(1000, 2))
    patch = rng.uniform([40, 60], [110, 90], size=(200, 2))  # one sign's worth of keypoints
    assert spatial_support(spread, camera) >= 200  # 48 cells of 80 x 80 px, nearly all holding 5 or more
    assert spatial_support(patch, camera) <= 20  # four cells at most
    assert spatial_support(np.zeros((0, 2)), camera) == 0
