"""Relocalization, tracking and rejection on a synthetic map with exact geometry.

The map is made without rendering: random 3D points on the walls of a 30 m x 8 m hall, each with
its own random ORB descriptor; keyframes and queries observe the points they see through a pinhole
camera, with pixel noise, a few flipped descriptor bits, orientation jitter and clutter features.
So the poses and every correct correspondence are known exactly.
"""

from __future__ import annotations

import pickle
from dataclasses import replace

import faiss
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from evac.core.camera import Camera
import evac.localize.localizer as localizer_module
from evac.localize.candidates import VoteConfig, descriptor_matches, descriptor_vote_candidates
from evac.localize.localizer import Localizer
from evac.localize.mapview import probes_for_recall
from evac.localize.matching import QueryFrame, match_by_bow
from evac.localize.timing import StageTimer
from evac.localize.tracker import Tracker, TrackingState
from evac.mapping.bundle import MapBundle, save_bundle
from evac.mapping.features import Features, OrbConfig
from evac.mapping.points import covisibility_edges, representative_descriptors, viewing_geometry
from evac.mapping.vocabulary import Vocabulary
from truth import assert_poses_close

CAMERA = Camera.from_hfov(640, 480, 70.0)
ORB = OrbConfig()
HALL = (30.0, 8.0, 2.8)


def wall_points(rng: np.random.Generator, count: int) -> np.ndarray:
    """Points on the four walls of the hall."""
    length, width, height = HALL
    side = rng.integers(0, 4, count)
    along = rng.uniform(0, 1, count)
    z = rng.uniform(0.1, height - 0.1, count)
    x = np.select([side == 0, side == 1, side == 2], [along * length, along * length, 0.0], length)
    y = np.select([side == 0, side == 1, side == 2], [0.0, width, along * width], along * width)
    return np.column_stack([x, y, z])


def camera_pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    """Camera-to-world at 1.6 m, looking horizontally along ``yaw`` (0 = +x)."""
    forward = np.array([np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([np.cross(down, forward), down, forward])
    pose[:3, 3] = [x, y, 1.6]
    return pose


def flip_bits(descriptors: np.ndarray, rng: np.random.Generator, *, max_bits: int) -> np.ndarray:
    """Flip on average up to ``max_bits / 2`` random bits per descriptor (per-row rate uniform)."""
    bits = np.unpackbits(descriptors, axis=1)
    rate = rng.uniform(0, max_bits / 256, size=(len(bits), 1))
    return np.packbits(bits ^ (rng.random(bits.shape) < rate), axis=1)


def observe(pose: np.ndarray, points: np.ndarray, descriptors: np.ndarray, angles: np.ndarray,
            rng: np.random.Generator, *, clutter: int = 150) -> tuple[Features, np.ndarray]:
    """What a camera sees: features of the visible points (+ clutter); returns (features, point per feature).

    Each point is detectable up to a distance of its own (6-20 m, from its index), at the octave
    that distance implies, as ORB's scale pyramid would.
    """
    reach = 6.0 + 14.0 * np.random.default_rng(len(points)).random(len(points))
    cam_from_world = np.linalg.inv(pose)
    local = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    depth = local[:, 2]
    uv = local[:, :2] / np.maximum(depth, 1e-9)[:, None] * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy]
    seen = np.flatnonzero((depth > 0.5) & (depth < reach) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0)
                          & (uv[:, 1] < 480))
    octave = np.clip(np.floor(np.log(reach[seen] / depth[seen]) / np.log(1.2)), 0, 7).astype(np.int32)
    xy = uv[seen] + rng.normal(scale=0.7, size=(len(seen), 2)) * 1.2 ** octave[:, None]
    descs = flip_bits(descriptors[seen], rng, max_bits=8)
    noise_xy = rng.uniform([0, 0], [640, 480], size=(clutter, 2))
    noise_desc = rng.integers(0, 256, size=(clutter, 32), dtype=np.uint8)
    features = Features(
        xy=np.concatenate([xy, noise_xy]).astype(np.float32),
        octave=np.concatenate([octave, rng.integers(0, 4, clutter)]).astype(np.int32),
        angle=np.concatenate([angles[seen] + rng.normal(scale=3.0, size=len(seen)),
                              rng.uniform(0, 360, clutter)]).astype(np.float32),
        response=np.ones(len(seen) + clutter, np.float32), size=np.full(len(seen) + clutter, 31, np.float32),
        descriptors=np.concatenate([descs, noise_desc]))
    return features, np.concatenate([seen, np.full(clutter, -1)])


def build_hall():
    """A map of the hall from 40 keyframes on a zig-zag walk, looking along and across it."""
    rng = np.random.default_rng(7)
    points = wall_points(rng, 6000)
    descriptors = rng.integers(0, 256, size=(len(points), 32), dtype=np.uint8)
    angles = rng.uniform(0, 360, len(points))
    xs = np.linspace(2, 28, 40)
    poses = np.stack([camera_pose(x, 4 + 2 * np.sin(x), yaw) for x, yaw in zip(xs, np.tile([0, 60, 180, -60], 10))])
    observed = [observe(pose, points, descriptors, angles, rng) for pose in poses]
    features = [f for f, _ in observed]
    feature_point = np.concatenate([p for _, p in observed])
    offsets = np.r_[0, np.cumsum([len(f) for f in features])]
    flat = {name: np.concatenate([getattr(f, name) for f in features]) for name in ("xy", "octave", "angle",
                                                                                    "descriptors")}
    observed_points = np.unique(feature_point[feature_point >= 0])
    remap = np.full(len(points), -1)
    remap[observed_points] = np.arange(len(observed_points))
    feature_point = np.where(feature_point >= 0, remap[np.maximum(feature_point, 0)], -1)
    feature_keyframe = np.repeat(np.arange(len(poses)), np.diff(offsets))
    has = np.flatnonzero(feature_point >= 0)
    obs_point, obs_keyframe = feature_point[has], feature_keyframe[has]
    xyz = points[observed_points]
    normals, ranges = viewing_geometry(xyz, obs_point, obs_keyframe, flat["octave"][has], poses[:, :3, 3],
                                       scale_factor=ORB.scale_factor, nlevels=ORB.nlevels)
    vocabulary = Vocabulary.train(flat["descriptors"], image_ids=feature_keyframe, k=10, depth=3, seed=0,
                                  max_samples=1500, iterations=3)
    bundle = MapBundle(
        camera=CAMERA, orb=ORB, keyframe_poses=poses, keyframe_timestamps=np.arange(len(poses), dtype=float),
        keyframe_offsets=offsets, feature_xy=flat["xy"], feature_octave=flat["octave"],
        feature_angle=flat["angle"], feature_descriptors=flat["descriptors"], feature_point=feature_point,
        feature_word=vocabulary.words(flat["descriptors"]), points_xyz=xyz,
        point_descriptors=representative_descriptors(len(xyz), obs_point, has, flat["descriptors"]),
        point_normals=normals, point_distance_range=ranges, covisibility=covisibility_edges(obs_point, obs_keyframe),
        vocabulary=vocabulary, floorplan_checksum="synthetic-hall",
        stats={"selfcheck": {"passed": True, "failures": []}})  # synthetic, not checked
    return bundle, points, descriptors, angles


@pytest.fixture(scope="module")
def hall():
    return build_hall()


def localizer_of(bundle: MapBundle, tmp_path_factory) -> Localizer:
    directory = save_bundle(bundle, tmp_path_factory.mktemp("hall") / "map")
    return Localizer(directory, bundle=bundle)


@pytest.fixture(scope="module")
def localizer(hall, tmp_path_factory) -> Localizer:
    return localizer_of(hall[0], tmp_path_factory)


def query(localizer: Localizer, features: Features) -> QueryFrame:
    return QueryFrame.from_features(features, CAMERA, localizer.world)


QUERY_POSES = [(5.3, 3.1, 20.0), (11.0, 5.5, 150.0), (17.5, 2.5, -40.0), (24.0, 4.8, 95.0), (8.2, 4.0, -120.0)]


@pytest.mark.parametrize("x, y, yaw", QUERY_POSES)
def test_relocalization_recovers_held_out_pose(hall, localizer, x, y, yaw):
    _, points, descriptors, angles = hall
    truth = camera_pose(x, y, yaw)
    features, _ = observe(truth, points, descriptors, angles, np.random.default_rng(int(x * 10)))
    result = localizer.relocalize(query(localizer, features), timer=StageTimer())
    assert result.success and result.inliers >= 50
    assert_poses_close(result.pose, truth, translation_m=0.05, rotation_deg=0.3)
    assert result.x == pytest.approx(x, abs=0.05) and result.y == pytest.approx(y, abs=0.05)
    assert np.degrees(result.heading) == pytest.approx(yaw, abs=0.5)
    assert {"candidates", "bow_matching", "pnp", "projection"} <= set(result.timings_ms)


def test_bow_matching_finds_mostly_true_correspondences(hall, localizer):
    bundle, points, descriptors, angles = hall
    truth = camera_pose(*QUERY_POSES[0])
    features, true_point = observe(truth, points, descriptors, angles, np.random.default_rng(1))
    frame = query(localizer, features)
    keyframe = int(np.argmin(np.linalg.norm(bundle.keyframe_poses[:, :3, 3] - truth[:3, 3], axis=1)))
    matches = match_by_bow(frame, localizer.world, keyframe)
    assert len(matches) >= 30
    matched_xyz = bundle.points_xyz[matches.points]
    true_xyz = points[np.maximum(true_point[matches.features], 0)]
    correct = (true_point[matches.features] >= 0) & np.all(np.isclose(matched_xyz, true_xyz), axis=1)
    assert correct.mean() > 0.9
    assert len(np.unique(matches.features)) == len(matches) == len(np.unique(matches.points))


def test_unknown_place_is_rejected(hall, localizer):
    rng = np.random.default_rng(11)
    elsewhere = wall_points(rng, 6000)  # another building: same geometry, other descriptors
    features, _ = observe(camera_pose(*QUERY_POSES[1]), elsewhere, rng.integers(0, 256, (6000, 32), dtype=np.uint8),
                          rng.uniform(0, 360, 6000), rng)
    result = localizer.relocalize(query(localizer, features), timer=StageTimer())
    assert not result.success and result.pose is None and result.x is None


def test_tracker_follows_a_walk_and_relocalizes_after_a_jump(hall, localizer):
    _, points, descriptors, angles = hall
    rng = np.random.default_rng(3)
    walk = [camera_pose(3 + 0.15 * i, 3.5 + 0.05 * i, 10 + 2 * i) for i in range(12)]
    walk += [camera_pose(22 + 0.15 * i, 5.0, 170 - 2 * i) for i in range(6)]  # the device jumps away
    tracker = Tracker(localizer)
    frames = [observe(pose, points, descriptors, angles, rng)[0] for pose in walk]
    stages = []
    for truth, features in zip(walk, frames):
        result = tracker.track_features(features, CAMERA)
        assert result.success and tracker.state is TrackingState.OK
        assert_poses_close(result.pose, truth, translation_m=0.1, rotation_deg=0.5)
        stages.append("motion" in result.timings_ms and "candidates" not in result.timings_ms)
    assert not stages[0] and all(stages[1:12])  # first frame relocalizes, then the motion model tracks
    assert not stages[12] and stages[13]  # the jump loses tracking: relocalized, then tracked again


def test_localizer_pickles_as_its_map_path(localizer):
    copy = pickle.loads(pickle.dumps(localizer))
    assert copy.map_dir == localizer.map_dir and copy.world.bundle.num_points == localizer.world.bundle.num_points


def test_vectorised_inverted_file_agrees_with_keyframe_database(hall, localizer):
    bundle, points, descriptors, angles = hall
    features, _ = observe(camera_pose(*QUERY_POSES[2]), points, descriptors, angles, np.random.default_rng(2))
    bow = query(localizer, features).bow
    found = localizer.world.bow_query(bow)
    database = bundle.keyframe_database()
    keyframes, shared = database.words_shared(bow)
    assert np.array_equal(found.keyframes, keyframes) and np.array_equal(found.shared_words, shared)
    assert np.allclose(found.scores, database.scores(bow, keyframes))


def test_point_parallax_is_the_widest_angle_between_observing_rays(hall, localizer):
    world = localizer.world
    bundle = world.bundle
    for point in (0, bundle.num_points // 2, bundle.num_points - 1):
        keyframes = world.point_keyframes[world.point_keyframe_offsets[point]:world.point_keyframe_offsets[point + 1]][:8]
        rays = bundle.points_xyz[point] - bundle.keyframe_poses[keyframes, :3, 3]
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        widest = np.degrees(np.arccos(np.clip((rays @ rays.T).min(), -1.0, 1.0)))
        assert world.point_parallax_deg[point] == pytest.approx(widest, abs=0.01)
    narrow = world.point_parallax_deg < localizer.config.min_parallax_deg
    assert not world.feature_mapped[np.isin(bundle.feature_point, np.flatnonzero(narrow))].any()


def test_descriptor_vote_ranks_the_keyframe_that_saw_the_view_first(hall, localizer):
    bundle, points, descriptors, angles = hall
    truth = camera_pose(*QUERY_POSES[3])
    features, true_point = observe(truth, points, descriptors, angles, np.random.default_rng(4))
    map_point_of = np.full(len(points), -1)
    map_point_of[cKDTree(points).query(bundle.points_xyz)[1]] = np.arange(bundle.num_points)
    seen = map_point_of[true_point[true_point >= 0]]
    seen = seen[seen >= 0]
    nearest, _ = localizer.world.observing_keyframes(seen)  # the keyframes sharing most of the view
    direct = descriptor_matches(features.descriptors, localizer.world)
    voted = descriptor_vote_candidates(direct, localizer.world, exclude=np.zeros(0, dtype=np.int64))
    assert 0 < len(voted) <= VoteConfig().candidates and int(voted[0]) in nearest[:3].tolist()
    assert int(voted[0]) not in descriptor_vote_candidates(direct, localizer.world, exclude=voted[:1]).tolist()


def test_descriptor_vote_relocalizes_when_the_bow_candidates_miss(hall, localizer, monkeypatch):
    _, points, descriptors, angles = hall
    truth = camera_pose(*QUERY_POSES[4])
    features, _ = observe(truth, points, descriptors, angles, np.random.default_rng(5))
    monkeypatch.setattr(localizer_module, "relocalization_candidates", lambda *args, **kwargs: np.zeros(0, np.int64))
    result = localizer.relocalize(query(localizer, features), timer=StageTimer())
    assert result.success and "vote" in result.timings_ms
    assert_poses_close(result.pose, truth, translation_m=0.05, rotation_deg=0.3)
    without = Localizer(localizer.map_dir, config=replace(localizer.config, vote=None), bundle=localizer.world.bundle)
    assert not without.relocalize(query(without, features), timer=StageTimer()).success


def test_direct_matches_relocalize_without_any_candidate_keyframe(hall, localizer, monkeypatch):
    """With no BoW and no voted keyframe, the vote's 2D-3D matches over the whole map place the frame on their own."""
    bundle, points, descriptors, angles = hall
    truth = camera_pose(*QUERY_POSES[1])
    features, true_point = observe(truth, points, descriptors, angles, np.random.default_rng(6))
    direct = descriptor_matches(features.descriptors, localizer.world)
    assert len(np.unique(direct.points)) == len(direct) == len(np.unique(direct.features))
    right = np.linalg.norm(bundle.points_xyz[direct.points] - points[np.maximum(true_point[direct.features], 0)],
                           axis=1) < 1e-6
    assert np.mean(right & (true_point[direct.features] >= 0)) > 0.8
    nothing = lambda *args, **kwargs: np.zeros(0, np.int64)  # noqa: E731
    monkeypatch.setattr(localizer_module, "relocalization_candidates", nothing)
    monkeypatch.setattr(localizer_module, "descriptor_vote_candidates", nothing)
    result = localizer.relocalize(query(localizer, features), timer=StageTimer())
    assert result.success and len(result.candidates) == 0
    assert_poses_close(result.pose, truth, translation_m=0.05, rotation_deg=0.3)
    without = Localizer(localizer.map_dir, config=replace(localizer.config, vote=replace(VoteConfig(), direct=False)),
                        bundle=localizer.world.bundle)
    assert not without.relocalize(query(without, features), timer=StageTimer()).success


@pytest.mark.parametrize("with_motion", [True, False])
def test_a_fresh_tracker_tracks_from_the_prior_a_request_carries(hall, localizer, with_motion):
    """Stateless tracking: every frame on a new tracker, started from the previous frame's pose (and the
    camera motion the device's own poses give), is tracked, not relocalized."""
    _, points, descriptors, angles = hall
    rng = np.random.default_rng(8)
    walk = [camera_pose(4 + 0.15 * i, 3.0 + 0.05 * i, 30 + 2 * i) for i in range(8)]
    device_from_world = camera_pose(1.0, -2.0, 40.0)  # the device's own world frame: somewhere else
    device = [device_from_world @ pose for pose in walk]
    first = Tracker(localizer).track_features(observe(walk[0], points, descriptors, angles, rng)[0], CAMERA)
    assert first.success
    previous = first.pose
    for i in range(1, len(walk)):
        tracker = Tracker(localizer)
        motion = np.linalg.inv(device[i]) @ device[i - 1] if with_motion else None
        tracker.start_from(previous, motion=motion)
        result = tracker.track_features(observe(walk[i], points, descriptors, angles, rng)[0], CAMERA)
        assert result.success and "motion" in result.timings_ms and "candidates" not in result.timings_ms
        assert_poses_close(result.pose, walk[i], translation_m=0.1, rotation_deg=0.5)
        previous = result.pose


def half_view(features: Features, *, left: bool) -> Features:
    """The features of one half of the image (left: x < 320)."""
    keep = (features.xy[:, 0] < CAMERA.width / 2) == left
    return Features(xy=features.xy[keep], octave=features.octave[keep], angle=features.angle[keep],
                    response=features.response[keep], size=features.size[keep], descriptors=features.descriptors[keep])


def joined(first: Features, second: Features) -> Features:
    """One frame holding both feature sets."""
    return Features(**{name: np.concatenate([getattr(first, name), getattr(second, name)])
                       for name in ("xy", "octave", "angle", "response", "size", "descriptors")})


def test_view_projection_matches_points_no_local_keyframe_observes(hall, localizer):
    """Projecting every map point in view finds the frame's points that the candidate's keyframes never saw,
    and they are the true ones."""
    bundle, points, descriptors, angles = hall
    truth = camera_pose(*QUERY_POSES[2])
    features, true_point = observe(truth, points, descriptors, angles, np.random.default_rng(12))
    frame, world = query(localizer, features), localizer.world
    nearest = int(np.argmin(np.linalg.norm(bundle.keyframe_poses[:, :3, 3] - truth[:3, 3], axis=1)))
    config = localizer.config
    _, local = localizer_module.extend_by_projection(frame, world, np.linalg.inv(truth),
                                                     localizer_module.Matches.empty(), np.array([nearest]),
                                                     projection=config.projection, pnp=config.pnp)
    _, everything = localizer_module.extend_by_projection(frame, world, np.linalg.inv(truth), local, None,
                                                          projection=config.view_projection, pnp=config.pnp)
    beyond = ~np.isin(everything.points, world.keyframe_points[nearest])
    assert beyond.sum() >= 30
    map_point_of = np.full(len(points), -1)
    map_point_of[cKDTree(points).query(bundle.points_xyz)[1]] = np.arange(bundle.num_points)
    seen_as = np.where(true_point >= 0, map_point_of[np.maximum(true_point, 0)], -1)
    assert np.mean(seen_as[everything.features[beyond]] == everything.points[beyond]) > 0.9


def test_a_frame_like_two_places_is_refused(hall, localizer):
    """A frame showing two places equally (half the view each) has two well-supported poses: the rival test refuses
    it, where taking the pose with more inliers would place it at one of them."""
    _, points, descriptors, angles = hall
    rng = np.random.default_rng(13)
    place_a, place_b = camera_pose(6.0, 4.0, 90.0), camera_pose(21.0, 4.0, -90.0)
    features = joined(half_view(observe(place_a, points, descriptors, angles, rng, clutter=0)[0], left=True),
                      half_view(observe(place_b, points, descriptors, angles, rng)[0], left=False))
    lenient = replace(localizer.config, max_position_std_m=0.05, decisive_inliers=10_000)  # half a view each: 4 cm
    either = Localizer(localizer.map_dir, config=replace(lenient, rival_ratio=None), bundle=localizer.world.bundle)
    placed = either.relocalize(query(either, features), timer=StageTimer())
    assert placed.success
    assert min(np.linalg.norm(placed.pose[:3, 3] - place[:3, 3]) for place in (place_a, place_b)) < 0.1
    strict = Localizer(localizer.map_dir, config=lenient, bundle=localizer.world.bundle)
    refused = strict.relocalize(query(strict, features), timer=StageTimer())
    assert not refused.success and refused.stage == localizer_module.Stage.GATES


def test_rival_needs_a_different_pose_with_nearly_as_many_inliers(localizer):
    def hypothesis(x: float, yaw: float, inliers: int) -> localizer_module.PoseHypothesis:
        matches = localizer_module.Matches(np.arange(inliers), np.arange(inliers))
        return localizer_module.PoseHypothesis(cam_from_world=np.linalg.inv(camera_pose(x, 4.0, yaw)), matches=matches,
                                               keyframe=0)

    best = hypothesis(10.0, 0.0, 100)
    ratio = localizer.config.rival_ratio
    assert localizer.has_rival(best, [best, hypothesis(11.0, 0.0, int(100 * ratio) + 5)])  # 1 m away, nearly as many
    assert localizer.has_rival(best, [hypothesis(10.0, 8.0, int(100 * ratio) + 1)])  # turned 8 deg
    assert not localizer.has_rival(best, [hypothesis(11.0, 0.0, int(100 * ratio) - 5)])  # too few inliers
    assert not localizer.has_rival(best, [hypothesis(10.2, 2.0, 99)])  # the same pose, nearly
    lenient = Localizer(localizer.map_dir, config=replace(localizer.config, rival_ratio=None),
                        bundle=localizer.world.bundle)
    assert not lenient.has_rival(best, [hypothesis(11.0, 0.0, 100)])


def test_points_in_reach_are_the_matched_points_near_enough_to_be_matched(localizer):
    world = localizer.world
    bundle = world.bundle
    usable = world.matchable_points
    far_end = bundle.point_distance_range[usable, 1]
    for centre in ([2.0, 4.0, 1.6], [15.0, 1.0, 1.6], [29.0, 7.0, 0.5], [60.0, 4.0, 1.6]):
        centre = np.array(centre)
        distance = np.linalg.norm(bundle.points_xyz[usable] - centre, axis=1)
        expected = usable[distance <= 1.2 * far_end]
        found = world.points_in_reach(centre)
        assert np.array_equal(found, expected)
        assert 0 < len(found) < len(usable) or centre[0] == 60.0


def test_the_descriptor_index_searches_the_fewest_lists_that_reach_its_recall():
    rng = np.random.default_rng(3)
    descriptors = rng.integers(0, 256, (20_000, 32), dtype=np.uint8)
    noise = np.packbits(rng.random((1000, 256)) < 0.15, axis=1)  # about 38 of 256 bits changed
    queries = descriptors[rng.choice(len(descriptors), 1000, replace=False)] ^ noise
    index = faiss.IndexBinaryIVF(faiss.IndexBinaryFlat(256), 256, 64)
    index.train(descriptors)
    index.add(descriptors)
    exact = faiss.IndexBinaryFlat(256)
    exact.add(descriptors)
    nearest = exact.search(queries, 1)[0][:, 0]

    def recall(probes: int) -> float:
        index.nprobe = probes
        return float(np.mean(index.search(queries, 1)[0][:, 0] == nearest))

    for target in (0.5, 0.9):
        probes = probes_for_recall(index, descriptors, queries, recall=target)
        assert recall(probes) >= target and (probes == 1 or recall(probes - 1) < target)
    assert probes_for_recall(index, descriptors, queries, recall=1.01) == index.nlist
