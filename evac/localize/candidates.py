"""Relocalization candidates, as ORB-SLAM2's ``KeyFrameDatabase::DetectRelocalizationCandidates``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.localize.mapview import BowQuery, LocalizationMap
from evac.localize.matching import Matches, unique_by_lowest
from evac.mapping.vocabulary import BowVector


@dataclass(frozen=True, kw_only=True)
class CandidateConfig:
    """Thresholds of the candidate search.

    Attributes:
        min_common_ratio: keep keyframes sharing more than this fraction of the best word count.
        covisible: covisible keyframes whose scores accumulate into a candidate's group score.
        min_group_ratio: keep groups scoring above this fraction of the best group.
        fallback: best-scoring other keyframes appended after the groups' (tried only when
            the groups' fail; 0 = ORB-SLAM's list alone), drawn from every keyframe sharing a word:
            the 0.8 x most-words cut can drop the right keyframe when a keyframe that saw much of
            the same texture from elsewhere shares more words.
        min_points: keyframes observing fewer map points are never candidates (a view out of an
            exit, say, has ORB features on the outside but no map points to match).
    """

    min_common_ratio: float = 0.8
    covisible: int = 10
    min_group_ratio: float = 0.75
    fallback: int = 6
    min_points: int = 50


def relocalization_candidates(bow: BowVector, world: LocalizationMap, *,
                              config: CandidateConfig = CandidateConfig()) -> np.ndarray:
    """Keyframes worth matching a query against, best group first.

    Keyframes sharing words with the query (inverted index) -> those sharing more than
    ``min_common_ratio`` x the maximum -> L1 score -> each one's score accumulated over its best
    covisible keyframes that also qualified -> groups above ``min_group_ratio`` x the best group,
    each represented by its best-scoring keyframe.

    Returns:
        (c,) keyframe ids, unique: the groups' best keyframes in decreasing group score, then up to
        ``fallback`` more of the keyframes sharing words, in decreasing L1 score.
    """
    found = world.bow_query(bow)
    mapped = world.keyframe_point_counts[found.keyframes] >= config.min_points
    found = BowQuery(found.keyframes[mapped], found.shared_words[mapped], found.scores[mapped])
    if len(found.keyframes) == 0:
        return np.zeros(0, dtype=np.int64)
    keep = found.shared_words > config.min_common_ratio * found.shared_words.max()
    score_of = dict(zip(found.keyframes[keep].tolist(), found.scores[keep].tolist()))
    groups: dict[int, float] = {}
    for keyframe, score in score_of.items():
        total, best_score, best = score, score, keyframe
        for neighbour in world.best_covisible(keyframe, count=config.covisible).tolist():
            if neighbour in score_of:
                total += score_of[neighbour]
                if score_of[neighbour] > best_score:
                    best_score, best = score_of[neighbour], neighbour
        groups[best] = max(groups.get(best, 0.0), total)
    threshold = config.min_group_ratio * max(groups.values())
    ranked = sorted((kf for kf, total in groups.items() if total > threshold), key=lambda kf: -groups[kf])
    if not ranked:  # every group at zero score: nothing resembles the query
        return np.zeros(0, dtype=np.int64)
    chosen = set(ranked)
    others = [int(kf) for kf in found.keyframes[np.argsort(-found.scores, kind="stable")] if int(kf) not in chosen]
    return np.array(ranked + others[:config.fallback], dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class VoteConfig:
    """The second candidate search, by descriptor votes (when no BoW candidate verifies).

    Attributes:
        candidates: keyframes returned at most.
        max_distance: Hamming distance of a query descriptor's nearest map point to count as a vote.
        ratio: nearest / second-nearest distance cap (an ambiguous descriptor votes for nothing).
        probes: least inverted lists of the descriptor index searched per query descriptor (more where the
            index needs them for :data:`evac.localize.mapview.DESCRIPTOR_RECALL`).
        min_points: as :attr:`CandidateConfig.min_points`.
        direct: the matches themselves are verified first, as a candidate of their own (PnP on them, then the
            projections), before the keyframes they vote for: on the tuning floors' walks relocalization went
            0.565 -> 0.638 (hall-0 clean), 0.705 -> 0.712 (office-2 clean), 0.369 -> 0.393 (hall-0 effects), no
            false positive added.
    """

    candidates: int = 2
    max_distance: int = 50
    ratio: float = 0.8
    probes: int = 4
    min_points: int = 50
    direct: bool = True


def descriptor_matches(descriptors: np.ndarray, world: LocalizationMap, *,
                       config: VoteConfig = VoteConfig()) -> Matches:
    """Each query descriptor's nearest map point over the whole map, when close enough and unambiguous.

    One approximate Hamming search of every query descriptor over all matched map points (faiss); a map point
    claimed by several query features keeps the closest. These are the vote's ballots, and 2D-3D matches for PnP
    on their own (direct matching, without retrieval).

    Arguments:
        descriptors: (n, 32) uint8 query descriptors.

    Returns:
        One correspondence per query feature and per map point at most.
    """
    if len(descriptors) == 0 or world.keyframe_point_counts.max(initial=0) == 0:
        return Matches.empty()
    index, indexed_points = world.descriptor_index()
    index.nprobe = max(config.probes, world.descriptor_probes)
    distances, rows = index.search(np.ascontiguousarray(descriptors, dtype=np.uint8), 2)
    nearest, second = distances[:, 0], np.where(rows[:, 1] >= 0, distances[:, 1], np.iinfo(np.int32).max)
    voting = np.flatnonzero((rows[:, 0] >= 0) & (nearest <= config.max_distance) & (nearest < config.ratio * second))
    points = indexed_points[rows[voting, 0]]
    keep = unique_by_lowest(points, nearest[voting])
    return Matches(features=voting[keep].astype(np.int64), points=points[keep].astype(np.int64))


def descriptor_vote_candidates(matches: Matches, world: LocalizationMap, *, exclude: np.ndarray,
                               config: VoteConfig = VoteConfig()) -> np.ndarray:
    """Keyframes observing most of the map points nearest to the query's descriptors.

    Each of the :func:`descriptor_matches` votes for every keyframe observing its point. Finds the right keyframe
    where quantisation breaks the BoW vote (blur and noise move descriptors across word boundaries, so the
    keyframe that saw the view shares few words with it).

    Arguments:
        matches: the query's :func:`descriptor_matches`.
        exclude: keyframes already tried.

    Returns:
        (c,) keyframe ids by decreasing votes, at most ``config.candidates``.
    """
    if len(matches) == 0:
        return np.zeros(0, dtype=np.int64)
    keyframes, _ = world.observing_keyframes(matches.points)
    keep = (world.keyframe_point_counts[keyframes] >= config.min_points) & ~np.isin(keyframes, exclude)
    return keyframes[keep][:config.candidates]
