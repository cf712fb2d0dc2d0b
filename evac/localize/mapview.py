"""The localizer's read-only view of a map bundle, with the lookups it needs per frame precomputed.

Built once at load time from a :class:`mapping.bundle.MapBundle`: world-to-camera keyframe poses,
the direct-index node of every keyframe feature, the keyframe database (inverted file), each
keyframe's covisible neighbours (best first), the map points each keyframe observes and the
keyframes observing each point, and each point's triangulation angle (points seen from too
narrow a baseline are left out of matching: their depth errors bias poses).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import faiss
import numpy as np
from scipy.spatial import cKDTree

from evac.mapping.bundle import MapBundle
from evac.mapping.features import DESCRIPTOR_BYTES
from evac.mapping.vocabulary import BowVector


REACH_FACTOR = 1.2
"""A map point is matched from at most this factor times the far end of its distance range (ORB-SLAM's
``MapPoint::isInFrustum``)."""
POINTS_PER_LIST = 400
"""Map points per inverted list of the descriptor index beyond its least number of lists (the density of the
128 lists set on the small floor's map of 52,000 points): a search then scans about as many points on any map.
With 128 lists on the whole school's 570,000 points the search was most of a relocalization (126 of 183 ms
per failing frame, docs/results/localization.md)."""
TRAIN_POINTS_PER_LIST = 64
"""The index's k-means is trained on at most this many points per list (a sample), so a large map loads fast."""
DESCRIPTOR_RECALL = 0.91
"""The index searches the fewest lists (at least ``VoteConfig.probes``) that find a map point's exact nearest
descriptor for this share of a sample of the map's own observations: the least recall that 128 lists and 4
probes, the setting tuned on them, give on the tuning maps (small floor 0.925, hall-0 0.913)."""
RECALL_SAMPLE = 1000
"""Observations the recall is measured on when the index is built."""
REACH_BANDS_M = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
"""Upper reaches (m) of the bands :meth:`LocalizationMap.points_in_reach` keeps one k-d tree per (the points
beyond the last band form one more)."""


def concatenated_ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``concatenate([arange(s, s + n) for s, n in zip(starts, lengths)])``, vectorised."""
    lengths = np.asarray(lengths, dtype=np.int64)
    offsets = np.cumsum(lengths) - lengths
    return np.repeat(np.asarray(starts, dtype=np.int64) - offsets, lengths) + np.arange(lengths.sum())


@dataclass
class BowQuery:
    """Keyframes sharing words with a query BoW vector.

    Attributes:
        keyframes: (m,) ids of the keyframes sharing at least one word.
        shared_words: (m,) how many words each shares.
        scores: (m,) DBoW2 L1 score ``1 - 0.5 |q - k|_1`` (= sum over shared words of min weight).
    """

    keyframes: np.ndarray
    shared_words: np.ndarray
    scores: np.ndarray


@dataclass
class LocalizationMap:
    """A map bundle plus precomputed indexes.

    Attributes:
        bundle: the map (arrays in the floorplan frame).
        min_parallax_deg: map points whose observing rays span a smaller angle are not matched.
        point_parallax_deg: (P,) largest angle between two rays observing each point (first 8 observations).
        feature_mapped: (F,) keyframe features observing a point that is matched.
        keyframe_cam_from_world: (K, 4, 4) world-to-camera keyframe poses.
        feature_node: (F,) vocabulary node at :attr:`matching_level` of every keyframe feature.
        inverted_offsets: (W + 1,) CSR offsets of the inverted file (word -> keyframes).
        inverted_keyframes: keyframes containing each word, word after word.
        inverted_weights: the word's BoW weight in each of those keyframes.
        neighbours: per keyframe, covisible keyframes by decreasing shared points.
        keyframe_points: per keyframe, the unique map points it observes.
        keyframe_point_counts: (K,) how many map points each keyframe observes.
        point_keyframe_offsets: (P + 1,) CSR offsets into ``point_keyframes``.
        point_keyframes: keyframes observing each point, point after point.
        matchable_points: the points matched at all (parallax at least ``min_parallax_deg``), ascending.
        descriptor_index_lists: least number of inverted lists (k-means cells) of :meth:`descriptor_index`;
            a larger map gets one per :data:`POINTS_PER_LIST` points.
        descriptor_probes: the fewest lists the index must search for :data:`DESCRIPTOR_RECALL` (set when
            it is built).
        reach_bands: per band of reach, (matched map points in it, k-d tree of their positions, the band's
            largest reach m), for :meth:`points_in_reach`.
    """

    bundle: MapBundle
    min_parallax_deg: float = 0.0
    point_parallax_deg: np.ndarray = field(init=False, repr=False)
    feature_mapped: np.ndarray = field(init=False, repr=False)
    keyframe_cam_from_world: np.ndarray = field(init=False, repr=False)
    feature_node: np.ndarray = field(init=False, repr=False)
    inverted_offsets: np.ndarray = field(init=False, repr=False)
    inverted_keyframes: np.ndarray = field(init=False, repr=False)
    inverted_weights: np.ndarray = field(init=False, repr=False)
    neighbours: list[np.ndarray] = field(init=False, repr=False)
    keyframe_points: list[np.ndarray] = field(init=False, repr=False)
    keyframe_point_counts: np.ndarray = field(init=False, repr=False)
    point_keyframe_offsets: np.ndarray = field(init=False, repr=False)
    point_keyframes: np.ndarray = field(init=False, repr=False)
    matchable_points: np.ndarray = field(init=False, repr=False)
    descriptor_index_lists: int = 128
    descriptor_probes: int = field(default=1, init=False)
    reach_bands: list[tuple[np.ndarray, cKDTree, float]] = field(init=False, repr=False)
    _descriptor_index: faiss.IndexBinaryIVF | None = field(default=None, init=False, repr=False)
    _indexed_points: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        bundle = self.bundle
        self.keyframe_cam_from_world = np.linalg.inv(bundle.keyframe_poses)
        vocabulary = bundle.vocabulary
        self.feature_node = vocabulary.ancestor_at_level(vocabulary.word_nodes(bundle.feature_word),
                                                         self.matching_level)
        self._build_inverted_file()
        self.neighbours = self._sorted_neighbours()
        obs_point, obs_keyframe, _ = bundle.observation_arrays()
        self.point_keyframes = obs_keyframe
        self.point_keyframe_offsets = np.searchsorted(obs_point, np.arange(bundle.num_points + 1))
        self.point_parallax_deg = self._parallax()
        usable = self.point_parallax_deg >= self.min_parallax_deg
        self.feature_mapped = (bundle.feature_point >= 0) & usable[np.maximum(bundle.feature_point, 0)]
        self.matchable_points = np.flatnonzero(usable)
        self.keyframe_points = []
        for keyframe in range(bundle.num_keyframes):
            span = bundle.keyframe_slice(keyframe)
            self.keyframe_points.append(np.unique(bundle.feature_point[span][self.feature_mapped[span]]))
        self.keyframe_point_counts = np.array([len(points) for points in self.keyframe_points], dtype=np.int64)
        self.reach_bands = self._reach_bands()

    @property
    def matching_level(self) -> int:
        """Vocabulary level of the nodes that BoW-guided matching compares within.

        The bundle's direct-index level, but at least 2 (k^2 nodes: level 1 of a small vocabulary
        leaves thousands of candidate pairs per node) and above the leaves.
        """
        vocabulary = self.bundle.vocabulary
        return max(1, min(vocabulary.depth - 1, max(2, vocabulary.direct_level)))

    @property
    def scale_factor(self) -> float:
        """ORB pyramid scale factor of the map's features."""
        return float(self.bundle.orb.scale_factor)

    @property
    def nlevels(self) -> int:
        """ORB pyramid levels."""
        return int(self.bundle.orb.nlevels)

    def bow_query(self, bow: BowVector) -> BowQuery:
        """Shared-word counts and L1 scores of every keyframe sharing a word with ``bow`` (one pass)."""
        starts = self.inverted_offsets[bow.words]
        lengths = self.inverted_offsets[bow.words + 1] - starts
        index = concatenated_ranges(starts, lengths)
        keyframes = self.inverted_keyframes[index]
        common = np.minimum(np.repeat(bow.weights, lengths), self.inverted_weights[index])
        count = self.bundle.num_keyframes
        shared = np.bincount(keyframes, minlength=count)
        scores = np.bincount(keyframes, weights=common, minlength=count)
        present = np.flatnonzero(shared)
        return BowQuery(keyframes=present, shared_words=shared[present], scores=scores[present])

    def descriptor_index(self) -> tuple[faiss.IndexBinaryIVF, np.ndarray]:
        """Approximate Hamming index (faiss ``IndexBinaryIVF``) over the matched map points' descriptors,
        built on first use (~0.6 s for 52,000 points), with :attr:`descriptor_probes`.

        Returns:
            (index, point id of each indexed row).
        """
        if self._descriptor_index is None:
            points = self.matchable_points
            descriptors = np.ascontiguousarray(self.bundle.point_descriptors[points], dtype=np.uint8)
            lists = max(self.descriptor_index_lists, len(points) // POINTS_PER_LIST)
            lists = max(1, min(lists, len(points) // 39))  # faiss wants 39 points per list
            index = faiss.IndexBinaryIVF(faiss.IndexBinaryFlat(8 * DESCRIPTOR_BYTES), 8 * DESCRIPTOR_BYTES, lists)
            rng = np.random.default_rng(0)
            sample = rng.choice(len(points), min(len(points), TRAIN_POINTS_PER_LIST * lists), replace=False)
            index.train(descriptors[np.sort(sample)])
            index.add(descriptors)
            self.descriptor_probes = self._probes_for_recall(index, descriptors, rng)
            self._descriptor_index, self._indexed_points = index, points
        return self._descriptor_index, self._indexed_points

    def _probes_for_recall(self, index: faiss.IndexBinaryIVF, descriptors: np.ndarray,
                           rng: np.random.Generator) -> int:
        """:func:`probes_for_recall` on a sample of the map's observed keyframe descriptors."""
        observed = np.flatnonzero(self.feature_mapped)
        if len(observed) == 0:
            return 1
        sample = np.sort(rng.choice(observed, min(len(observed), RECALL_SAMPLE), replace=False))
        queries = np.ascontiguousarray(self.bundle.feature_descriptors[sample], dtype=np.uint8)
        return probes_for_recall(index, descriptors, queries, recall=DESCRIPTOR_RECALL)

    def points_in_reach(self, centre: np.ndarray) -> np.ndarray:
        """The matched map points (parallax at least ``min_parallax_deg``) a camera at ``centre`` is near
        enough to match: within :data:`REACH_FACTOR` x their distance range's far end (sorted ids). Costs
        the points near the camera, not all of the map's."""
        found = [points[tree.query_ball_point(centre, reach, return_sorted=False)]
                 for points, tree, reach in self.reach_bands]
        found = np.concatenate(found) if found else np.zeros(0, dtype=np.int64)
        reach = REACH_FACTOR * self.bundle.point_distance_range[found, 1]
        return np.sort(found[np.linalg.norm(self.bundle.points_xyz[found] - centre, axis=1) <= reach])

    def best_covisible(self, keyframe: int, *, count: int = 10) -> np.ndarray:
        """The ``count`` keyframes sharing most map points with ``keyframe`` (best first)."""
        return self.neighbours[keyframe][:count]

    def local_points(self, keyframes: np.ndarray) -> np.ndarray:
        """Unique map points observed by any of the given keyframes."""
        if len(keyframes) == 0:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate([self.keyframe_points[int(k)] for k in keyframes]))

    def observing_keyframes(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keyframes observing any of the points, and how many of the points each observes.

        Returns:
            (keyframe ids, counts), by decreasing count.
        """
        points = np.asarray(points, dtype=np.int64)
        starts, stops = self.point_keyframe_offsets[points], self.point_keyframe_offsets[points + 1]
        lengths = stops - starts
        if lengths.sum() == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        keyframes, counts = np.unique(self.point_keyframes[concatenated_ranges(starts, lengths)], return_counts=True)
        order = np.argsort(-counts, kind="stable")
        return keyframes[order], counts[order]

    def _parallax(self, *, most: int = 8) -> np.ndarray:
        """(P,) largest angle (deg) between the viewing rays of each point's first ``most`` observations."""
        bundle = self.bundle
        starts, counts = self.point_keyframe_offsets[:-1], np.minimum(np.diff(self.point_keyframe_offsets), most)
        rays = np.full((bundle.num_points, most, 3), np.nan, dtype=np.float32)
        point = np.repeat(np.arange(bundle.num_points), counts)
        slot = np.arange(len(point)) - np.repeat(np.cumsum(counts) - counts, counts)
        keyframes = self.point_keyframes[concatenated_ranges(starts, counts)]
        ray = bundle.points_xyz[point] - bundle.keyframe_poses[keyframes, :3, 3]
        rays[point, slot] = ray / np.linalg.norm(ray, axis=1, keepdims=True)
        cosines = np.einsum("pik,pjk->pij", rays, rays)
        return np.degrees(np.arccos(np.clip(np.nanmin(cosines.reshape(len(rays), -1), axis=1), -1.0, 1.0)))

    def _reach_bands(self) -> list[tuple[np.ndarray, cKDTree, float]]:
        usable = self.matchable_points
        reach = REACH_FACTOR * self.bundle.point_distance_range[usable, 1]
        band = np.searchsorted(np.array(REACH_BANDS_M), reach)
        bands = []
        for b in np.unique(band):
            points = usable[band == b]
            bands.append((points, cKDTree(self.bundle.points_xyz[points]), float(reach[band == b].max())))
        return bands

    def _build_inverted_file(self) -> None:
        bows = [self.bundle.keyframe_bow(k) for k in range(self.bundle.num_keyframes)]
        words = np.concatenate([b.words for b in bows]).astype(np.int64)
        keyframes = np.repeat(np.arange(len(bows)), [len(b) for b in bows])
        weights = np.concatenate([b.weights for b in bows])
        order = np.argsort(words, kind="stable")
        self.inverted_keyframes, self.inverted_weights = keyframes[order], weights[order]
        self.inverted_offsets = np.searchsorted(words[order], np.arange(self.bundle.vocabulary.num_words + 1))

    def _sorted_neighbours(self) -> list[np.ndarray]:
        edges = np.asarray(self.bundle.covisibility, dtype=np.int64).reshape(-1, 3)
        both = np.concatenate([edges, edges[:, [1, 0, 2]]])
        both = both[np.lexsort((-both[:, 2], both[:, 0]))]
        starts = np.searchsorted(both[:, 0], np.arange(self.bundle.num_keyframes + 1))
        return [both[starts[k]:starts[k + 1], 1] for k in range(self.bundle.num_keyframes)]


def probes_for_recall(index: faiss.IndexBinaryIVF, descriptors: np.ndarray, queries: np.ndarray, *,
                      recall: float) -> int:
    """The fewest inverted lists ``index`` (holding ``descriptors``) must search to return the exact nearest
    descriptor (by Hamming distance) of at least ``recall`` of ``queries``."""
    exact = faiss.IndexBinaryFlat(8 * DESCRIPTOR_BYTES)
    exact.add(descriptors)
    nearest = exact.search(queries, 1)[0][:, 0]
    for probes in range(1, index.nlist + 1):
        index.nprobe = probes
        if np.mean(index.search(queries, 1)[0][:, 0] == nearest) >= recall:
            return probes
    return index.nlist
