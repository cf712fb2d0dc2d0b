"""Synthetic footage: pictures agree with the ground truth, textures do not repeat, CLI contract."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy import ndimage
from skimage.morphology import skeletonize

from evac import floorplan
from evac.core.camera import Camera, read_camera
from evac.cli import main
from evac.core.trajectory import Trajectory, pose_errors, read_tum
from evac.floorplan.bundled import path as bundled_path
from evac.floorplan.generate import generate
from evac.synth import Renderer, WalkKind, build_building, cached_walk, make_walk, read_depth, render_walk
from evac.synth.bench import gray, orb_matches, verified_count
from evac.synth.device import device_trajectory
from evac.synth.effects import VIDEO_EXPOSURE_MS, Effects, blur_poses
from evac.synth.motion import camera_poses
from evac.synth.route import RoutePlanner
from evac.synth.building import corridor_rooms
from evac.synth.walk import PlaceKind, find_places, tour_both_ways

CAMERA = Camera.from_hfov(640, 480, 65)


@pytest.fixture(scope="module")
def small_renderer(small_plan) -> Renderer:
    return Renderer(build_building(small_plan, seed=3), CAMERA, seed=3)


def subpixel(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Keypoints refined to sub-pixel corner positions."""
    refined = points.astype(np.float32).reshape(-1, 1, 2).copy()
    cv2.cornerSubPix(image, refined, (3, 3), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
    return refined.reshape(-1, 2).astype(np.float64)


def essential_rotation(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (a to b) from the essential matrix: RANSAC (1 px), refined by LMedS on its inliers.

    Returns:
        (R, inliers) with ``inliers`` a bool mask over the matches.
    """
    E, mask = cv2.findEssentialMat(pa, pb, CAMERA.K, cv2.RANSAC, 0.9999, 1.0)
    inliers = mask.ravel().astype(bool)
    refined, keep = cv2.findEssentialMat(pa[inliers], pb[inliers], CAMERA.K, cv2.LMEDS, 0.9999, 1.0)
    if refined is not None and refined.shape == (3, 3):
        E = refined
        inliers[np.flatnonzero(inliers)[keep.ravel() == 0]] = False
    _, R, _, _ = cv2.recoverPose(E, pa[inliers], pb[inliers], CAMERA.K)
    return R, inliers


def rotation_angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


@pytest.mark.slow
def test_frames_agree_with_ground_truth(small_renderer):
    walk = make_walk(small_renderer.building, WalkKind.MAPPING, fps=10, seed=0)
    speed = np.linalg.norm(np.diff(walk.positions, axis=0), axis=1) * 10
    turn = np.array([rotation_angle_deg(p[:3, :3].T @ q[:3, :3]) for p, q in zip(walk.poses[:-1], walk.poses[1:])]) * 10
    # a 3 s stretch of steady walking (mapping walks also turn on the spot, where E is degenerate)
    # round a room (corridor views look 20 m down to an exit and the sky beyond it)
    building = small_renderer.building
    label = building.room_of_cell[building.plan.world_to_cell(walk.positions[:-1, :2])]
    in_room = (label >= 0) & ~np.isin(label, sorted(corridor_rooms(building)))
    window = np.convolve((speed > 0.7) & (turn < 25) & in_room, np.ones(30), mode="valid")
    start = int(np.flatnonzero(window == 30)[0])
    pairs = [(start + k, start + k + 5) for k in range(0, 25, 6)]
    checked = 0
    for a, b in pairs:
        fa, fb = small_renderer.render(walk.poses[a]), small_renderer.render(walk.poses[b])
        ga, gb = gray(fa.image), gray(fb.image)
        pa, pb, _ = orb_matches(ga, gb, features=3000)
        pa, pb = subpixel(ga, pa), subpixel(gb, pb)
        R, inliers = essential_rotation(pa, pb)
        assert inliers.sum() >= 100
        # lift a's inliers with the rendered depth, move them by the GT relative pose, project into b;
        # keypoints on an occlusion edge are skipped (the rounded pixel's depth may be the other surface's,
        # or the sky's, which has none)
        ua, ub = pa[inliers], pb[inliers]
        rows, cols = np.round(ua[:, 1]).astype(int), np.round(ua[:, 0]).astype(int)
        near, far = ndimage.minimum_filter(fa.depth, size=3)[rows, cols], ndimage.maximum_filter(fa.depth, size=3)[rows, cols]
        with np.errstate(invalid="ignore"):  # keypoints inside the sky stay in, and count as failures below
            edge = np.isfinite(near) & (~np.isfinite(far) | (far - near > 0.02 * near))
        ua, ub, rows, cols = ua[~edge], ub[~edge], rows[~edge], cols[~edge]
        z = fa.depth[rows, cols]
        rays = np.column_stack([(ua - [CAMERA.cx, CAMERA.cy]) / [CAMERA.fx, CAMERA.fy], np.ones(len(ua))])
        world = walk.poses[a] @ np.column_stack([rays * z[:, None], np.ones(len(ua))]).T
        in_b = (np.linalg.inv(walk.poses[b]) @ world)[:3].T
        projected = (CAMERA.K @ in_b.T).T
        with np.errstate(invalid="ignore"):  # points on the sky (no depth) count as failures
            error = np.linalg.norm(projected[:, :2] / projected[:, 2:] - ub, axis=1)
        assert np.mean(error < 3.0) >= 0.9, f"pair {a}-{b}: median error {np.median(error):.2f} px"
        truth = walk.poses[b][:3, :3].T @ walk.poses[a][:3, :3]
        assert rotation_angle_deg(R.T @ truth) < 2.0, f"pair {a}-{b}"
        checked += 1
    assert checked == len(pairs)


def _view(x: float, y: float, yaw_deg: float) -> np.ndarray:
    return camera_poses(np.array([[x, y, 1.65]]), np.radians([yaw_deg]), np.radians([-5.0]), np.zeros(1))[0]


def test_textures_do_not_repeat(small_renderer):
    # Rooms N1 and N2 of the small floor are identical in shape, 8 m apart: only texture tells them apart.
    here = gray(small_renderer.render(_view(4.1, 10.0, 80)).image)
    beside = gray(small_renderer.render(_view(4.4, 10.0, 83)).image)
    twin = gray(small_renderer.render(_view(12.1, 10.0, 80)).image)
    corridor_far = gray(small_renderer.render(_view(14.0, 7.3, 0)).image)
    corridor = gray(small_renderer.render(_view(5.0, 7.3, 0)).image)
    near = verified_count(*orb_matches(here, beside)[:2])
    assert near >= 150
    assert verified_count(*orb_matches(here, twin)[:2]) <= 0.1 * near
    assert verified_count(*orb_matches(corridor, corridor_far)[:2]) <= 0.1 * near


@pytest.mark.slow
def test_cli_writes_consistent_footage(tmp_path, capsys):
    out = tmp_path / "clip"
    code = main(["synth", "--floorplan", str(bundled_path("small")), "--out", str(out), "--seconds", "0.5",
                 "--fps", "4", "--depth", "--quiet", "--seed", "2", "--json"])
    assert code == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 3
    camera = read_camera(out / "camera.yaml")
    truth, device = read_tum(out / "groundtruth.txt"), read_tum(out / "device_poses.txt")
    assert (camera.width, camera.height) == (640, 480) and np.isclose(camera.fx, CAMERA.fx)
    assert len(truth) == len(device) == 3 == len(list((out / "frames").glob("*.jpg")))
    np.testing.assert_allclose(device.poses[0], np.eye(4), atol=1e-6)
    # the same walk and the same view render again from the written ground truth
    renderer = Renderer(build_building(floorplan.load(bundled_path("small"))), camera)  # scene seed 0
    depth = read_depth(out / "depth" / "000002.png")
    rendered = renderer.render(truth.poses[2]).depth
    valid = np.isfinite(depth)
    assert valid.mean() > 0.95
    # TUM stores 6 decimals: a pose rounded by 1e-6 may flip a few pixels at depth edges
    assert np.mean(np.abs(depth[valid] - rendered[valid]) < 2e-3) > 0.999


@pytest.mark.parametrize("argv, message", [
    (["synth", "--floorplan", "/nonexistent/map.yaml", "--out", "OUT"], "floorplan file not found"),
    (["synth", "--floorplan", "SMALL", "--out", "OUT", "--fps", "0"], "fps must lie"),
    (["synth", "--floorplan", "SMALL", "--out", "OUT", "--hfov", "400"], "hfov must lie"),
    (["synth", "--floorplan", "SMALL", "--out", "OUT", "--blur", "--exposure-ms", "0"], "exposure must lie"),
    (["synth", "--floorplan", "SMALL", "--out", "OUT", "--distortion", "0.1,x"], "--distortion expects four numbers"),
    (["synth", "--floorplan", "SMALL", "--out", "/proc/version/clip"], "cannot create the output folder"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    argv = [str(bundled_path("small")) if a == "SMALL" else str(tmp_path / "o") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_distortion_renders_the_lens_model(small_plan):
    lens = Camera(width=640, height=480, fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy,
                  dist=np.array([-0.25, 0.08, 0.001, -0.0005]))
    building = build_building(small_plan, seed=1)
    pose = _view(6.0, 7.3, 10)
    pinhole = Renderer(building, CAMERA, seed=1).render(pose)
    distorted = Renderer(building, lens, seed=1).render(pose)
    # OpenCV's forward model maps each pinhole pixel into the distorted render
    map_x, map_y = cv2.initUndistortRectifyMap(lens.K, lens.dist, None, CAMERA.K, (640, 480), cv2.CV_32FC1)
    depth = cv2.remap(distorted.depth, map_x, map_y, cv2.INTER_LINEAR)
    image = cv2.remap(distorted.image, map_x, map_y, cv2.INTER_LINEAR)
    inner = (slice(40, 440), slice(60, 580))
    seen = np.isfinite(pinhole.depth[inner]) & np.isfinite(depth[inner])
    difference = np.abs(depth[inner] - pinhole.depth[inner])[seen]
    assert seen.mean() > 0.9
    assert np.median(difference) < 2e-3 and np.mean(difference < 0.05) > 0.97
    grey = lambda im: cv2.cvtColor(im, cv2.COLOR_BGR2GRAY).astype(float)
    assert np.median(np.abs(grey(image)[inner] - grey(pinhole.image)[inner])) < 4
    with np.errstate(invalid="ignore"):  # and the lens does distort: the raw renders differ
        assert np.mean(np.abs(distorted.depth - pinhole.depth)[inner][seen] > 0.05) > 0.3


@pytest.mark.slow
def test_camera_effects_change_images_not_ground_truth(tmp_path):
    clean = render_walk(bundled_path("small"), tmp_path / "clean", seconds=0.1, fps=10, progress=False)
    rough = render_walk(bundled_path("small"), tmp_path / "rough", seconds=0.1, fps=10, noise=True, blur=True,
                        exposure_drift=True, jpeg_quality=40, progress=False)
    assert (clean / "groundtruth.txt").read_text() == (rough / "groundtruth.txt").read_text()
    for name in ("000000.jpg", "000001.jpg"):
        a = cv2.imread(str(clean / "frames" / name)).astype(float)
        b = cv2.imread(str(rough / "frames" / name)).astype(float)
        assert np.abs(a - b).mean() > 2
        assert (rough / "frames" / name).stat().st_size < (clean / "frames" / name).stat().st_size


def test_blur_spans_the_camera_exposure_whatever_rate_frames_are_kept_at():
    def walk(fps: float) -> Trajectory:  # 1 m/s along x
        t = np.arange(0, 2, 1 / fps)
        poses = np.tile(np.eye(4), (len(t), 1, 1))
        poses[:, 0, 3] = t
        return Trajectory(timestamps=t, poses=poses)

    for exposure_ms in (VIDEO_EXPOSURE_MS, 100.0):
        spans = [np.ptp(blur_poses(walk(fps), int(fps), focal=500.0, effects=Effects(blur=True, exposure_ms=exposure_ms))
                        [:, 0, 3]) for fps in (5.0, 30.0)]
        np.testing.assert_allclose(spans, exposure_ms / 1000, atol=1e-9)


@pytest.fixture(scope="module")
def small_walks(small_renderer):
    building = small_renderer.building
    return {(kind, seed): make_walk(building, kind, fps=10, seed=seed) for kind in WalkKind for seed in (0, 1)}


def test_walks_are_human_smooth_and_deterministic(small_renderer, small_walks):
    planner = RoutePlanner(small_renderer.building.plan)
    for (kind, seed), walk in small_walks.items():
        xyz = walk.positions
        speed = np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1) * 10
        turn = [rotation_angle_deg(p[:3, :3].T @ q[:3, :3]) * 10 for p, q in zip(walk.poses[:-1], walk.poses[1:])]
        assert speed.max() < 1.6, (kind, seed)
        if speed.sum() / 10 > 10:  # long enough to reach walking pace (short query walks are not)
            moving = speed[speed > 0.5]  # pace 1.2-1.5 m/s on straights; slower round corners and room loops
            assert 1.2 < np.percentile(moving, 90) < 1.5 and 0.8 < np.median(moving), (kind, seed)
        assert 1.45 < xyz[:, 2].min() and xyz[:, 2].max() < 1.85
        assert max(turn) < 70.0
        assert planner.clearance_at(xyz[:, :2]).min() >= 0.25
        again = make_walk(small_renderer.building, kind, fps=10, seed=seed)
        np.testing.assert_array_equal(again.poses, walk.poses)
    for kind in WalkKind:
        first, second = small_walks[kind, 0], small_walks[kind, 1]
        assert len(first) != len(second) or not np.allclose(first.poses, second.poses)


def test_mapping_walk_enters_every_room(small_renderer, small_walks):
    rooms = [p.xy for p in find_places(small_renderer.building, RoutePlanner(small_renderer.building.plan))
             if p.kind == PlaceKind.ROOM]
    assert len(rooms) == 6
    positions = small_walks[WalkKind.MAPPING, 0].positions[:, :2]
    for centre in rooms:
        assert np.linalg.norm(positions - centre, axis=1).min() < 0.5


def _one_way_corridor_points(plan, building, walk) -> float:
    """Fraction of corridor centre-line points the walk passes (within the corridor's half-width) one way only."""
    planner = RoutePlanner(plan)
    corridor = np.isin(building.room_of_cell, list(corridor_rooms(building))) & (planner.clearance >= 0.5)
    rc = np.argwhere(skeletonize(corridor))
    points = plan.cell_to_world(rc[:, 0], rc[:, 1])
    step = np.diff(walk.positions[:, :2], axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.02
    where, heading = walk.positions[1:, :2][moving], np.arctan2(step[moving, 1], step[moving, 0])
    one_way = 0
    for point, reach in zip(points, planner.clearance_at(points)):
        near = heading[np.linalg.norm(where - point, axis=1) < reach]
        spread = np.abs((near[:, None] - near[None] + np.pi) % (2 * np.pi) - np.pi)
        one_way += not (spread.size and spread.max() > np.radians(135))
    return one_way / len(points)


@pytest.mark.parametrize("kind, seed", [("hall", 0), ("school", 5)])
def test_mapping_walk_walks_every_corridor_both_ways(kind, seed):
    plan = generate(kind, seed)
    building = build_building(plan)
    walk = make_walk(building, WalkKind.MAPPING, fps=2.5, seed=0)
    assert _one_way_corridor_points(plan, building, walk) <= 0.02  # a visit-every-place tour left 3-26 %


def test_the_tour_takes_every_edge_once_in_each_direction():
    edges = {0: {1, 3}, 1: {0, 2, 3}, 2: {1, 3}, 3: {0, 1, 2, 4}, 4: {3}}  # two cycles and a leaf
    costs = np.arange(25, dtype=float).reshape(5, 5) % 7
    order = tour_both_ways(edges, 0, costs)
    steps = list(zip(order[:-1], order[1:]))
    assert order[0] == order[-1] == 0
    assert sorted(steps) == sorted((a, b) for a, ends in edges.items() for b in ends)


def test_device_poses_drift_slowly_from_the_start_frame(small_walks):
    truth = small_walks[WalkKind.MAPPING, 0]
    device = device_trajectory(truth, seed=0)
    np.testing.assert_allclose(device.poses[0], np.eye(4), atol=1e-9)
    error, _ = pose_errors(truth.poses[0] @ device.poses, truth.poses)
    walked = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(truth.positions, axis=0), axis=1))])
    assert error[-1] > 0.01  # it does drift ...
    assert np.all(error <= 0.03 * walked + 0.02)  # ... by a few per cent of the distance walked at most


def test_cached_walk_renders_once_and_never_returns_partial_footage(tmp_path, monkeypatch):
    monkeypatch.setenv("EVAC_CACHE", str(tmp_path))
    options = dict(walk="query", seconds=0.1, fps=10, seed=4, progress=False)
    (tmp_path / "footage").mkdir()
    first = cached_walk(bundled_path("small"), **options)
    stamp = (first / "meta.json").stat().st_mtime_ns
    assert cached_walk(bundled_path("small"), **options) == first
    assert (first / "meta.json").stat().st_mtime_ns == stamp
    assert not list((tmp_path / "footage").glob(".partial-*"))
    other = cached_walk(bundled_path("small"), **{**options, "seed": 5})
    assert other != first and other.parent == first.parent
