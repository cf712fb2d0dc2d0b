"""ORB features, Hamming matching, the vocabulary tree and the map bundle format."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from evac.core.camera import Camera
from evac.mapping.bundle import MapBundleError, load_bundle, read_manifest, save_bundle
from evac.mapping.features import FeatureError, MatchConfig, OrbConfig, extract, hamming, hamming_pairs, match
from evac.mapping.points import representative_descriptors
from evac.mapping.vocabulary import BowVector, KeyframeDatabase, Vocabulary


def _texture(shape=(480, 640), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.random((shape[0] // 8, shape[1] // 8)).astype(np.float32)
    image = cv2.resize(noise, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    image = cv2.GaussianBlur(image, (0, 0), 1.0)
    return np.clip((image - image.min()) / np.ptp(image) * 255, 0, 255).astype(np.uint8)


def _noisy_copies(prototypes: np.ndarray, copies: np.ndarray, *, flip: float, rng) -> np.ndarray:
    bits = np.unpackbits(prototypes[copies], axis=1)
    return np.packbits(bits ^ (rng.random(bits.shape) < flip), axis=1)


def test_orb_matches_recover_a_known_shift():
    image = _texture()
    shifted = np.roll(image, shift=(7, -12), axis=(0, 1))
    a, b = extract(image), extract(shifted)
    assert 800 <= len(a) <= OrbConfig().nfeatures and a.descriptors.shape == (len(a), 32)
    matches = match(a.descriptors, b.descriptors)
    assert len(matches) > 300
    offset = b.xy[matches[:, 1]] - a.xy[matches[:, 0]]
    inside = (a.xy[matches[:, 0], 0] < 600) & (a.xy[matches[:, 0], 1] < 460)
    assert np.median(offset[inside], axis=0) == pytest.approx([-12, 7], abs=0.5)


def test_extract_undistorts_keypoints_and_rejects_bad_images():
    image = _texture()
    camera = Camera(width=640, height=480, fx=500, fy=500, cx=320, cy=240, dist=np.array([-0.2, 0.05, 0, 0]))
    raw, ideal = extract(image), extract(image, camera=camera)
    expected = cv2.undistortPoints(raw.xy.reshape(-1, 1, 2).astype(np.float64), camera.K, camera.dist,
                                   P=camera.K).reshape(-1, 2)
    assert np.allclose(ideal.xy, expected, atol=1e-3)
    with pytest.raises(FeatureError):
        extract(np.zeros((10, 10), dtype=np.float32))


def test_hamming_agrees_with_opencv_norm():
    rng = np.random.default_rng(1)
    a, b = rng.integers(0, 256, (40, 32), dtype=np.uint8), rng.integers(0, 256, (30, 32), dtype=np.uint8)
    expected = np.array([[cv2.norm(x, y, cv2.NORM_HAMMING) for y in b] for x in a])
    assert np.array_equal(hamming(a, b), expected)
    assert np.array_equal(hamming_pairs(a[:30], b), np.diag(expected[:30]))
    with pytest.raises(FeatureError):
        hamming(a[:, :16], b)


def test_ratio_test_rejects_ambiguous_matches():
    rng = np.random.default_rng(2)
    base = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    query = base.copy()
    query[:, :2] ^= 0xFF  # 16 bits from its train descriptor ...
    twin = base.copy()
    twin[:, 31] ^= 1  # ... and 17 bits from that descriptor's near twin: ambiguous
    assert len(match(query, np.concatenate([base, twin]), MatchConfig(mutual=False))) == 0
    assert len(match(query, base, MatchConfig(mutual=False))) == 50
    unique = match(base, base[::-1])
    assert np.array_equal(unique[:, 1], 49 - unique[:, 0]) and len(unique) == 50


def test_vocabulary_words_cluster_noisy_copies_and_score_is_l1():
    rng = np.random.default_rng(3)
    prototypes = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    labels = rng.integers(0, 300, 30_000)
    descriptors = _noisy_copies(prototypes, labels, flip=0.04, rng=rng)
    images = rng.integers(0, 100, len(descriptors))
    vocab = Vocabulary.train(descriptors, image_ids=images, k=10, depth=3, seed=0)
    assert vocab.depth == 3 and vocab.k == 10 and vocab.num_words <= 1000
    # a fresh noisy copy of a prototype usually lands in the word most of its training copies use
    words = vocab.words(descriptors)
    majority = np.array([np.bincount(words[labels == p]).argmax() for p in range(300)])
    probe_labels = rng.integers(0, 300, 2000)
    probe_words = vocab.words(_noisy_copies(prototypes, probe_labels, flip=0.04, rng=rng))
    assert np.mean(probe_words == majority[probe_labels]) > 0.9
    bow_a, fv_a = vocab.transform(descriptors[:500])
    bow_b, _ = vocab.transform(descriptors[500:1000])
    assert abs(bow_a.weights.sum() - 1) < 1e-9 and np.all(np.diff(bow_a.words) > 0)
    assert Vocabulary.score(bow_a, bow_a) == pytest.approx(1.0)
    dense = np.zeros((2, vocab.num_words))
    dense[0, bow_a.words], dense[1, bow_b.words] = bow_a.weights, bow_b.weights
    assert Vocabulary.score(bow_a, bow_b) == pytest.approx(1 - 0.5 * np.abs(dense[0] - dense[1]).sum())
    # direct index: every feature appears once, under the ancestor of its word at direct_level
    assert sorted(np.concatenate(fv_a.features).tolist()) == list(range(500))
    node = vocab.ancestor_at_level(vocab.word_nodes(words[:500]), vocab.direct_level)
    for n, feats in fv_a.as_dict().items():
        assert np.all(node[feats] == n)


def test_keyframe_database_counts_shared_words():
    rng = np.random.default_rng(4)
    descriptors = rng.integers(0, 256, (5000, 32), dtype=np.uint8)
    vocab = Vocabulary.train(descriptors, k=10, depth=2, seed=1)
    database = KeyframeDatabase(vocab.num_words)
    bows = [vocab.transform(descriptors[i * 500:(i + 1) * 500])[0] for i in range(10)]
    for i, bow in enumerate(bows):
        database.add(i, bow)
    query = bows[3]
    ids, counts = database.words_shared(query)
    expected = [len(np.intersect1d(query.words, bow.words)) for bow in bows]
    assert np.array_equal(counts, np.array(expected)[ids]) and 3 in ids
    assert database.scores(query, [3])[0] == pytest.approx(1.0)
    _, _, scores = database.query(query)  # one vectorised pass: the pairwise L1 scores
    assert np.allclose(scores, [Vocabulary.score(query, bows[i]) for i in ids])
    database.add(99, BowVector(words=np.zeros(0, dtype=np.int32), weights=np.zeros(0)))
    assert np.allclose(database.scores(query, [99, 3]), [0.0, 1.0])


def test_point_statistics_follow_orbslam_definitions(toy_bundle):
    bundle = toy_bundle
    point, keyframes, features = bundle.observation_arrays()
    p = int(point[0])
    kfs, feats = bundle.point_observations(p)
    rays = bundle.points_xyz[p] - bundle.keyframe_poses[kfs, :3, 3]
    mean = (rays / np.linalg.norm(rays, axis=1, keepdims=True)).mean(axis=0)
    assert np.allclose(bundle.point_normals[p], mean / np.linalg.norm(mean))
    first = np.argmin(kfs)
    d_max = np.linalg.norm(rays[first]) * 1.2 ** bundle.feature_octave[feats[first]]
    assert bundle.point_distance_range[p] == pytest.approx([d_max / 1.2**7, d_max])
    shared = len(np.intersect1d(bundle.feature_point[bundle.keyframe_slice(0)][:70],
                                bundle.feature_point[bundle.keyframe_slice(1)][:70]))
    edge = bundle.covisibility[(bundle.covisibility[:, 0] == 0) & (bundle.covisibility[:, 1] == 1)]
    assert (shared >= 15) == (len(edge) == 1) and (len(edge) == 0 or edge[0, 2] == shared)
    assert np.all(bundle.covisibility[:, 2] >= 15)


def test_representative_descriptor_has_least_median_distance():
    rng = np.random.default_rng(6)
    centre = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    copies = _noisy_copies(centre, np.zeros(7, dtype=int), flip=0.1, rng=rng)
    copies[3] = centre[0]  # the undisturbed one is closest to all others
    chosen = representative_descriptors(1, np.zeros(7, dtype=int), np.arange(7), copies)
    assert np.array_equal(chosen[0], centre[0])


def test_bundle_round_trip(tmp_path, toy_bundle):
    bundle = toy_bundle
    out = save_bundle(bundle, tmp_path / "map")
    loaded = load_bundle(out)
    for name in ("keyframe_poses", "feature_descriptors", "feature_point", "points_xyz", "covisibility"):
        assert np.array_equal(getattr(loaded, name), getattr(bundle, name))
    assert loaded.camera.fx == pytest.approx(bundle.camera.fx) and loaded.orb == bundle.orb
    assert np.array_equal(loaded.keyframe_bow(2).words, bundle.keyframe_bow(2).words)
    assert np.array_equal(loaded.covisible(0), bundle.covisible(0))
    ids, _ = loaded.keyframe_database().words_shared(loaded.keyframe_bow(4))
    assert 4 in ids
    assert read_manifest(out)["counts"]["keyframes"] == 6
    save_bundle(bundle, out)  # replacing an existing bundle leaves no staging folders behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map"]


@pytest.mark.parametrize("damage", ["truncate", "flip_byte", "edit_manifest", "version", "missing",
                                    "bad_json", "counts"])
def test_damaged_bundle_is_refused(tmp_path, damage, toy_bundle):
    out = save_bundle(toy_bundle, tmp_path / "map")
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    array = out / "points_xyz.npy"
    if damage == "truncate":
        array.write_bytes(array.read_bytes()[:-100])
    elif damage == "flip_byte":
        data = bytearray(array.read_bytes())
        data[-5] ^= 0xFF
        array.write_bytes(bytes(data))
    elif damage == "edit_manifest":
        manifest["files"]["points_xyz"]["shape"] = [100, 3]
        manifest_path.write_text(json.dumps(manifest))
    elif damage == "version":
        manifest["format_version"] = 99
        manifest_path.write_text(json.dumps(manifest))
    elif damage == "missing":
        array.unlink()
    elif damage == "bad_json":
        manifest_path.write_text(manifest_path.read_text()[:50])
    elif damage == "counts":
        manifest["counts"]["map_points"] = 5
        manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(MapBundleError):
        load_bundle(out)


def test_bundle_for_another_floorplan_is_refused(tmp_path, small_plan, toy_bundle):
    out = save_bundle(toy_bundle, tmp_path / "map")
    with pytest.raises(MapBundleError, match="another floorplan"):
        load_bundle(out, floorplan=small_plan)
