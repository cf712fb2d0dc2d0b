"""Keyframe pairs to match, verified pairwise matches, and feature tracks across keyframes.

Pairs are each keyframe with its ``window`` predecessors plus, for revisits, the
``retrieved`` best-scoring earlier keyframes by bag-of-words (DBoW2 L1 score). Tracks are
the connected components of the match graph over all keyframe features; a component
holding two features of one keyframe is inconsistent and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from evac.core.progress import progress_bar
from evac.mapping.keyframes import Keyframe, verified_matches
from evac.mapping.vocabulary import KeyframeDatabase


@dataclass(frozen=True, kw_only=True)
class PairConfig:
    """Which keyframe pairs are matched and when a pair counts (this project's values, chosen on the
    bundled floors' synthetic walks).

    Attributes:
        window: each keyframe is matched with this many predecessors (sequential pairs).
        retrieved: and with at most this many earlier keyframes beyond the window, best BoW score first
            (revisits, loop closures).
        min_score: least BoW similarity score of such a retrieved keyframe (L1 score in [0, 1]).
        min_matches: a pair counts when this many matches pass the epipolar check.
    """

    window: int = 6
    retrieved: int = 3
    min_score: float = 0.05
    min_matches: int = 25


@dataclass
class Tracks:
    """Feature tracks: observation ``o`` is global feature ``feature[o]`` in track ``track[o]``.

    Attributes:
        track: (O,) track id per observation, sorted.
        feature: (O,) global feature index (keyframe offsets applied).
        count: number of tracks.
    """

    track: np.ndarray
    feature: np.ndarray
    count: int


def candidate_pairs(keyframes: list[Keyframe], bows: list, database: KeyframeDatabase,
                    config: PairConfig = PairConfig()) -> np.ndarray:
    """(m, 2) keyframe index pairs (i < j): sequential neighbours plus BoW-retrieved revisits."""
    pairs = {(i - d, i) for i in range(len(keyframes)) for d in range(1, config.window + 1) if i - d >= 0}
    for j in range(len(keyframes)):
        ids, _, scores = database.query(bows[j])
        earlier = ids < j - config.window
        earlier, scores = ids[earlier], scores[earlier]
        if len(earlier) == 0:
            continue
        best = np.argsort(-scores)[:config.retrieved]
        pairs.update((int(earlier[b]), j) for b in best if scores[b] >= config.min_score)
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


def match_pairs(keyframes: list[Keyframe], pairs: np.ndarray, offsets: np.ndarray, *,
                config: PairConfig = PairConfig(), progress: bool = True) -> np.ndarray:
    """Verified matches of all pairs as (k, 2) global feature index pairs."""
    found = []
    for i, j in progress_bar(pairs, show=progress, desc="matching", unit="pair"):
        local = verified_matches(keyframes[i].features, keyframes[j].features)
        if len(local) >= config.min_matches:
            found.append(local + [offsets[i], offsets[j]])
    return np.concatenate(found) if found else np.zeros((0, 2), dtype=np.int64)


def build_tracks(matches: np.ndarray, feature_keyframe: np.ndarray) -> Tracks:
    """Connected components of the match graph, minus those seen twice by a keyframe."""
    total = len(feature_keyframe)
    graph = coo_matrix((np.ones(len(matches)), (matches[:, 0], matches[:, 1])), shape=(total, total))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    member = np.flatnonzero(sizes[labels] >= 2)
    keyframe_pairs = np.unique(np.stack([labels[member], feature_keyframe[member]], axis=1), axis=0)
    distinct_keyframes = np.bincount(keyframe_pairs[:, 0], minlength=len(sizes))
    consistent = distinct_keyframes[labels[member]] == sizes[labels[member]]
    member = member[consistent]
    order = np.argsort(labels[member], kind="stable")
    member = member[order]
    _, track = np.unique(labels[member], return_inverse=True)
    return Tracks(track=track.astype(np.int64), feature=member.astype(np.int64),
                  count=int(track.max()) + 1 if len(track) else 0)
