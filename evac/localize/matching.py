"""2D-3D matching of a query frame against the map (ORB-SLAM ``ORBmatcher``).

- :func:`match_by_bow`: ``SearchByBoW`` — query features vs. keyframes' map-point features that fall
  in the same vocabulary node of the direct index, ratio + distance test, rotation-consistency histogram.
- :func:`match_by_projection`: ``SearchByProjection`` — map points projected with a pose guess, matched to
  the query keypoints inside a search window scaled by the predicted octave, after
  viewing-direction and distance-range checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from evac.core.camera import Camera
from evac.localize.mapview import REACH_FACTOR, LocalizationMap, concatenated_ranges
from evac.core.geometry import project
from evac.mapping.features import Features, hamming_pairs
from evac.mapping.vocabulary import BowVector

NO_MATCH_DISTANCE = 257  # above any Hamming distance of 256-bit descriptors


@dataclass
class QueryFrame:
    """One image's ORB features; their BoW vector and direct-index nodes are computed on first use
    (a frame that tracking places needs neither).

    Attributes:
        features: ORB features (undistorted pixels).
        camera: the query's intrinsics.
        world: the map whose vocabulary quantises the features.
        dense: the features were detected with the localizer's dense settings.
    """

    features: Features
    camera: Camera
    world: LocalizationMap = field(repr=False)
    dense: bool = False
    _tree: cKDTree | None = field(default=None, repr=False)
    _words: np.ndarray | None = field(default=None, repr=False)
    _bow: BowVector | None = field(default=None, repr=False)
    _nodes: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def from_features(cls, features: Features, camera: Camera, world: LocalizationMap, *,
                      dense: bool = False) -> "QueryFrame":
        """A frame of these features, to be quantised with the map's vocabulary."""
        return cls(features=features, camera=camera, world=world, dense=dense)

    @property
    def words(self) -> np.ndarray:
        """(n,) vocabulary word of each feature."""
        if self._words is None:
            vocabulary = self.world.bundle.vocabulary
            self._words = (vocabulary.words(self.features.descriptors) if len(self.features)
                           else np.zeros(0, dtype=np.int32))
        return self._words

    @property
    def bow(self) -> BowVector:
        """L1-normalised BoW vector."""
        if self._bow is None:
            self._bow = self.world.bundle.vocabulary.bow_from_words(self.words)
        return self._bow

    @property
    def nodes(self) -> np.ndarray:
        """(n,) vocabulary node (at the map's matching level) of each feature."""
        if self._nodes is None:
            vocabulary = self.world.bundle.vocabulary
            self._nodes = vocabulary.ancestor_at_level(vocabulary.word_nodes(self.words), self.world.matching_level)
        return self._nodes

    @property
    def tree(self) -> cKDTree:
        """k-d tree over the keypoint positions (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.features.xy)
        return self._tree


@dataclass(frozen=True, kw_only=True)
class BowMatchConfig:
    """ORB-SLAM's relocalization ``SearchByBoW(pKF, F, ...)`` settings (ORBmatcher(0.75, true)).

    Attributes:
        ratio: best / second-best Hamming distance cap (ORB-SLAM's ``mfNNratio`` 0.75 in relocalization).
        max_distance: Hamming distance cap in bits (ORB-SLAM's ``TH_LOW`` = 50).
        check_orientation: keep only matches whose keypoint rotation agrees with the three most common
            rotations (ORB-SLAM's rotation histogram).
        histogram_bins: bins of that rotation histogram over 360 deg (ORB-SLAM's ``HISTO_LENGTH`` = 30).
    """

    ratio: float = 0.75
    max_distance: int = 50
    check_orientation: bool = True
    histogram_bins: int = 30


@dataclass(frozen=True, kw_only=True)
class ProjectionConfig:
    """Search by projection settings.

    Attributes:
        window_px: search radius at octave 0 (scaled by ``scale_factor ** predicted octave``).
        max_distance: Hamming distance cap.
        ratio: best / second-best ratio cap.
        min_viewing_cos: cosine between the viewing ray and the point's mean viewing direction.
        neighbours: keypoints examined per projected point (nearest first).
        level_slack: keypoint octaves accepted around the predicted one.
    """

    window_px: float = 10.0
    max_distance: int = 100
    ratio: float = 0.8
    min_viewing_cos: float = 0.5
    neighbours: int = 16
    level_slack: int = 1


@dataclass
class Matches:
    """2D-3D correspondences: query feature indices and map point indices, same length."""

    features: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.features)

    def merged(self, other: "Matches") -> "Matches":
        """Both sets (callers keep them disjoint in features and points)."""
        return Matches(np.concatenate([self.features, other.features]), np.concatenate([self.points, other.points]))

    def subset(self, keep: np.ndarray) -> "Matches":
        """The correspondences where ``keep`` is true."""
        return Matches(self.features[keep], self.points[keep])

    @classmethod
    def empty(cls) -> "Matches":
        """No correspondences."""
        return cls(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


def group_order(groups: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Order of pairs by group, then by distance (one integer sort: distances are < 512)."""
    return np.argsort(groups.astype(np.int64) * 512 + distances, kind="stable")


def best_two_per_group(groups: np.ndarray, distances: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For candidate pairs grouped by ``groups``, the best pair per group and the second-best distance.

    Returns:
        (pair index of each group's best, best distance, second-best distance or NO_MATCH_DISTANCE).
    """
    order = group_order(groups, distances)
    sorted_groups = groups[order]
    first = np.flatnonzero(np.r_[True, sorted_groups[1:] != sorted_groups[:-1]])
    has_second = np.r_[first[1:], len(order)] - first > 1
    second = np.where(has_second, distances[order[np.minimum(first + 1, len(order) - 1)]], NO_MATCH_DISTANCE)
    return order[first], distances[order[first]], second


def unique_by_lowest(keys: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Indices keeping, for every repeated key, only the entry with the lowest distance."""
    order = group_order(keys, np.asarray(distances, dtype=np.int64))
    first = np.r_[True, keys[order][1:] != keys[order][:-1]][:len(order)]
    return np.sort(order[first])


def rotation_consistent(angle_difference_deg: np.ndarray, *, bins: int = 30) -> np.ndarray:
    """Matches whose keypoint-orientation change falls in the three fullest histogram bins.

    As ORB-SLAM's ``ComputeThreeMaxima``: the 2nd and 3rd bins count only with >= 10% of the 1st.
    """
    if len(angle_difference_deg) == 0:
        return np.zeros(0, dtype=bool)
    index = np.rint(np.mod(angle_difference_deg, 360.0) * bins / 360.0).astype(int) % bins
    counts = np.bincount(index, minlength=bins)
    ranked = np.argsort(-counts, kind="stable")[:3]
    kept = [b for rank, b in enumerate(ranked) if rank == 0 or counts[b] >= 0.1 * counts[ranked[0]]]
    return np.isin(index, [b for b in kept if counts[b] > 0])


def same_node_pairs(keyframe_nodes: np.ndarray, query_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (keyframe feature, query feature) index pairs that share a direct-index node."""
    order = np.argsort(query_nodes, kind="stable")
    sorted_nodes = query_nodes[order]
    low = np.searchsorted(sorted_nodes, keyframe_nodes, side="left")
    counts = np.searchsorted(sorted_nodes, keyframe_nodes, side="right") - low
    return np.repeat(np.arange(len(keyframe_nodes)), counts), order[concatenated_ranges(low, counts)]


def match_by_bow(frame: QueryFrame, world: LocalizationMap, keyframes: np.ndarray, *,
                 config: BowMatchConfig = BowMatchConfig()) -> Matches:
    """Match the query's features to keyframes' map points through the vocabulary's direct index.

    For every map-point feature of the keyframes, the query features under the same vocabulary node
    are compared; the nearest is kept when within ``max_distance`` and ``ratio`` x the second nearest.
    A query feature claimed twice keeps its closest map point; then the rotation-consistency
    histogram drops matches whose orientation change disagrees with the dominant ones.

    Arguments:
        frame: the query.
        world: the map.
        keyframes: keyframe ids (a candidate, possibly with its covisible keyframes).
        config: ratio, distance cap, orientation check.

    Returns:
        One correspondence per query feature and per map point at most.
    """
    bundle = world.bundle
    spans = [bundle.keyframe_slice(int(k)) for k in np.atleast_1d(keyframes)]
    owned = np.concatenate([np.arange(span.start, span.stop) for span in spans])
    mapped = owned[world.feature_mapped[owned]]
    left, right = same_node_pairs(world.feature_node[mapped], frame.nodes)
    if len(left) == 0:
        return Matches.empty()
    distances = hamming_pairs(bundle.feature_descriptors[mapped[left]], frame.features.descriptors[right])
    best, best_distance, second = best_two_per_group(left, distances)
    good = (best_distance <= config.max_distance) & (best_distance < config.ratio * second)
    best, best_distance = best[good], best_distance[good]
    keyframe_features, query_features = mapped[left[best]], right[best]
    keep = unique_by_lowest(query_features, best_distance)
    keyframe_features, query_features, best_distance = keyframe_features[keep], query_features[keep], best_distance[keep]
    if config.check_orientation:
        rotation = bundle.feature_angle[keyframe_features] - frame.features.angle[query_features]
        consistent = rotation_consistent(rotation, bins=config.histogram_bins)
        keyframe_features, query_features = keyframe_features[consistent], query_features[consistent]
        best_distance = best_distance[consistent]
    points = bundle.feature_point[keyframe_features]
    keep = unique_by_lowest(points, best_distance)
    return Matches(features=query_features[keep].astype(np.int64), points=points[keep].astype(np.int64))


def visible_points(world: LocalizationMap, points: np.ndarray, cam_from_world: np.ndarray, camera: Camera, *,
                   min_viewing_cos: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map points that project inside the image, within their distance range and viewing cone.

    Returns:
        (positions in ``points`` of the kept ones, their (m, 2) pixels, their predicted octaves).
    """
    xyz = world.bundle.points_xyz[points]
    uv, depth = project(camera, cam_from_world, xyz)
    inside = np.flatnonzero((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0)
                            & (uv[:, 1] < camera.height))  # the image first: the tests below on those only
    centre = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    rays = xyz[inside] - centre
    distance = np.linalg.norm(rays, axis=1)
    low, high = world.bundle.point_distance_range[points[inside]].T
    cosine = np.einsum("ij,ij->i", rays, world.bundle.point_normals[points[inside]]) / np.maximum(distance, 1e-9)
    keep = (distance >= 0.8 * low) & (distance <= REACH_FACTOR * high) & (cosine >= min_viewing_cos)
    ratio = np.maximum(high[keep], 1e-9) / np.maximum(distance[keep], 1e-9)
    octave = np.clip(np.ceil(np.log(np.maximum(ratio, 1.0)) / np.log(world.scale_factor)), 0, world.nlevels - 1)
    return inside[keep], uv[inside[keep]], octave.astype(np.int32)


def viewing_keyframes(world: LocalizationMap, cam_from_world: np.ndarray, camera: Camera, *, count: int,
                      min_viewing_cos: float = 0.5) -> np.ndarray:
    """The ``count`` keyframes observing most of the map points a camera at this pose would see (in the
    image, distance range and viewing cone; occlusion is not checked), best first."""
    centre = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    near = world.points_in_reach(centre)
    kept, _, _ = visible_points(world, near, cam_from_world, camera, min_viewing_cos=min_viewing_cos)
    keyframes, _ = world.observing_keyframes(near[kept])
    return keyframes[:count]


def match_by_projection(frame: QueryFrame, world: LocalizationMap, points: np.ndarray, cam_from_world: np.ndarray, *,
                        taken: np.ndarray | None = None, descriptors: np.ndarray | None = None,
                        config: ProjectionConfig = ProjectionConfig()) -> Matches:
    """Project map points with a pose guess and match each to a keypoint in its search window.

    Arguments:
        frame: the query.
        world: the map.
        points: candidate map point indices (not yet matched).
        cam_from_world: 4x4 pose guess.
        taken: (n,) bool, query features already matched (skipped); default none.
        descriptors: (len(points), 32) descriptors to compare instead of the map points' own (a
            tracker passes the previous frame's, which look far more like the next frame than
            descriptors from the mapping views do); default the map points'.
        config: window, thresholds.

    Returns:
        New correspondences, one per query feature and per map point at most.
    """
    if len(points) == 0 or len(frame.features) == 0:
        return Matches.empty()
    points = np.asarray(points)
    descriptors = world.bundle.point_descriptors[points] if descriptors is None else np.asarray(descriptors)
    kept, uv, octave = visible_points(world, points, cam_from_world, frame.camera,
                                      min_viewing_cos=config.min_viewing_cos)
    points, descriptors = points[kept], descriptors[kept]
    if len(points) == 0:
        return Matches.empty()
    radius = config.window_px * world.scale_factor ** octave
    k = min(config.neighbours, len(frame.features))
    distance_px, neighbour = frame.tree.query(uv, k=k, distance_upper_bound=float(radius.max()))
    distance_px, neighbour = distance_px.reshape(len(uv), k), neighbour.reshape(len(uv), k)
    valid = distance_px <= radius[:, None]
    safe = np.where(valid, neighbour, 0)
    level = frame.features.octave[safe]
    valid &= (level >= octave[:, None] - config.level_slack) & (level <= octave[:, None] + config.level_slack)
    if taken is not None:
        valid &= ~taken[safe]
    rows, cols = np.nonzero(valid)
    if len(rows) == 0:
        return Matches.empty()
    candidates = safe[rows, cols]
    hamming = hamming_pairs(descriptors[rows], frame.features.descriptors[candidates])
    best, best_distance, second = best_two_per_group(rows, hamming)
    good = (best_distance <= config.max_distance) & (best_distance <= config.ratio * second)
    best, best_distance = best[good], best_distance[good]
    keep = unique_by_lowest(candidates[best], best_distance)
    return Matches(features=candidates[best][keep].astype(np.int64), points=points[rows[best]][keep].astype(np.int64))
