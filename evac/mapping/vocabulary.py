"""A DBoW2-style vocabulary tree for ORB descriptors, and a keyframe database (inverted file).

- :meth:`Vocabulary.train` builds the tree by hierarchical k-majority clustering
  (k-means++ seeding with Hamming distance, centres = bitwise majority), ``k`` children
  per node, ``depth`` levels; the leaves are the words. Word weights are tf-idf with
  ``idf = log(N / n_w)`` over the training images (DBoW2 ``TF_IDF``).
- :meth:`Vocabulary.transform` turns an image's descriptors into a :class:`BowVector`
  (sorted word ids + L1-normalised weights) and a :class:`FeatureVector` (direct index:
  node at ``direct_level`` -> feature indices, for BoW-guided matching as ORB-SLAM's
  ``SearchByBoW``). The descent through the tree is vectorised over all descriptors.
- :meth:`Vocabulary.score`: DBoW2's L1 score ``1 - 0.5 * |a - b|_1`` of normalised vectors.
- :class:`KeyframeDatabase`: word -> (keyframe, weight) inverted file;
  :meth:`KeyframeDatabase.words_shared` counts the words each keyframe shares with a query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from evac.core.errors import EvacError
from evac.mapping.features import DESCRIPTOR_BYTES, check_descriptors, hamming

_FAR = 10_000  # distance given to missing children in the padded child table


class VocabularyError(EvacError):
    """A vocabulary that cannot be trained or loaded."""


@dataclass(frozen=True)
class BowVector:
    """Bag-of-words vector: sorted unique word ids with L1-normalised tf-idf weights."""

    words: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.words)


@dataclass(frozen=True)
class FeatureVector:
    """Direct index: for each vocabulary node at the chosen level, the features below it.

    Attributes:
        nodes: (m,) sorted unique node ids.
        features: m arrays of feature indices (into the image's feature list), one per node.
    """

    nodes: np.ndarray
    features: tuple[np.ndarray, ...]

    def as_dict(self) -> dict[int, np.ndarray]:
        """``{node id: feature indices}``."""
        return {int(n): f for n, f in zip(self.nodes, self.features)}


@dataclass
class Vocabulary:
    """A vocabulary tree over 256-bit descriptors.

    Attributes:
        node_descriptors: (N, 32) uint8 cluster centres; node 0 is the root (zeros).
        children: (N, k) int32 child node ids, -1 padded; a node without children is a leaf (word).
        node_word: (N,) int32 word id of a leaf node, -1 for inner nodes.
        idf: (W,) float64 word weights.
        direct_level: tree level (root = 0) used by the direct index.
    """

    node_descriptors: np.ndarray
    children: np.ndarray
    node_word: np.ndarray
    idf: np.ndarray
    direct_level: int
    _node_level: np.ndarray = field(init=False, repr=False)
    _node_parent: np.ndarray = field(init=False, repr=False)
    _word_node: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._check_shapes()
        self._node_parent = np.full(len(self.children), -1, dtype=np.int32)
        self._node_level = np.zeros(len(self.children), dtype=np.int32)
        parents, slots = np.nonzero(self.children >= 0)
        self._node_parent[self.children[parents, slots]] = parents
        frontier, level = np.zeros(1, dtype=np.int64), 0
        while len(frontier):  # one level of the tree at a time
            frontier, level = self.children[frontier].ravel(), level + 1
            frontier = frontier[frontier >= 0]
            self._node_level[frontier] = level
        self._word_node = np.flatnonzero(self.node_word >= 0)[np.argsort(self.node_word[self.node_word >= 0])]

    @property
    def k(self) -> int:
        """Branching factor."""
        return int(self.children.shape[1])

    @property
    def depth(self) -> int:
        """Number of levels below the root."""
        return int(self._node_level.max())

    @property
    def num_words(self) -> int:
        """Number of words (leaves)."""
        return len(self.idf)

    # --- training ------------------------------------------------------------------------------

    @classmethod
    def train(cls, descriptors: np.ndarray, *, image_ids: np.ndarray | None = None, k: int = 10,
              depth: int | None = None, direct_level: int | None = None, max_samples: int = 20_000,
              iterations: int = 10, seed: int = 0) -> "Vocabulary":
        """Train a vocabulary on descriptors (hierarchical k-majority).

        Arguments:
            descriptors: (n, 32) uint8 training descriptors.
            image_ids: (n,) image each descriptor came from, for idf = log(N / n_w);
                without it every word gets weight 1.
            k: branching factor.
            depth: levels; default :func:`depth_for` the number of descriptors.
            direct_level: level of the direct index; default ``max(1, depth - 2)``.
            max_samples: at most this many descriptors are clustered per node
                (all are then assigned to the nearest centre).
            iterations: k-majority iterations per node.
            seed: random seed.
        Returns:
            The trained :class:`Vocabulary`.
        """
        descriptors = check_descriptors(descriptors)
        if len(descriptors) < k:
            raise VocabularyError(f"need at least k={k} descriptors to train a vocabulary, got {len(descriptors)}")
        if k < 2:
            raise VocabularyError(f"branching factor k must be >= 2, got {k}")
        depth = depth_for(len(descriptors), k=k) if depth is None else depth
        if depth < 1:
            raise VocabularyError(f"depth must be >= 1, got {depth}")
        builder = _TreeBuilder(k=k, max_samples=max_samples, iterations=iterations,
                               rng=np.random.default_rng(seed))
        builder.grow(descriptors, depth=depth)
        node_descriptors, children, node_word = builder.arrays()
        vocab = cls(node_descriptors=node_descriptors, children=children, node_word=node_word,
                    idf=np.ones(int(node_word.max()) + 1), direct_level=max(1, depth - 2)
                    if direct_level is None else direct_level)
        if image_ids is not None:
            vocab.idf = vocab._idf_from_images(descriptors, np.asarray(image_ids))
        return vocab

    def _idf_from_images(self, descriptors: np.ndarray, image_ids: np.ndarray) -> np.ndarray:
        if image_ids.shape != (len(descriptors),):
            raise VocabularyError(f"image_ids must have one entry per descriptor ({len(descriptors)}), "
                                  f"got shape {image_ids.shape}")
        words = self.words(descriptors)
        pairs = np.unique(np.stack([words, image_ids.astype(np.int64)], axis=1), axis=0)
        images_with_word = np.bincount(pairs[:, 0], minlength=self.num_words)
        num_images = len(np.unique(image_ids))
        return np.log(num_images / np.maximum(images_with_word, 1))

    # --- lookup --------------------------------------------------------------------------------

    def descend(self, descriptors: np.ndarray, *, block: int = 50_000) -> np.ndarray:
        """Leaf node reached by each descriptor, descending to the nearest child at every level.

        Returns:
            (n,) int32 node ids of leaves.
        """
        descriptors = check_descriptors(descriptors)
        nodes = np.zeros(len(descriptors), dtype=np.int32)
        centres = self.node_descriptors.view(np.uint64)
        for start in range(0, len(descriptors), block):
            query = descriptors[start:start + block].view(np.uint64)
            current = nodes[start:start + block]
            for _ in range(self.depth):
                active = np.flatnonzero(self.children[current, 0] >= 0)
                if len(active) == 0:
                    break
                kids = self.children[current[active]]
                distance = np.bitwise_count(query[active, None, :] ^ centres[np.maximum(kids, 0)]).sum(axis=2)
                distance = np.where(kids >= 0, distance, _FAR)
                current[active] = kids[np.arange(len(active)), np.argmin(distance, axis=1)]
        return nodes

    def words(self, descriptors: np.ndarray) -> np.ndarray:
        """(n,) int32 word id of each descriptor."""
        return self.node_word[self.descend(descriptors)]

    def ancestor_at_level(self, nodes: np.ndarray, level: int) -> np.ndarray:
        """The ancestor at ``level`` of each node (a node above that level is returned as is)."""
        nodes = np.asarray(nodes, dtype=np.int32).copy()
        for _ in range(self.depth):
            deeper = self._node_level[nodes] > level
            if not deeper.any():
                break
            nodes[deeper] = self._node_parent[nodes[deeper]]
        return nodes

    def word_nodes(self, words: np.ndarray) -> np.ndarray:
        """Leaf node id of each word id."""
        return self._word_node[np.asarray(words, dtype=np.int64)]

    # --- vectors ---------------------------------------------------------------------------------

    def transform(self, descriptors: np.ndarray) -> tuple[BowVector, FeatureVector]:
        """BoW vector and direct-index feature vector of one image's descriptors."""
        words = self.words(descriptors) if len(descriptors) else np.zeros(0, dtype=np.int32)
        return self.bow_from_words(words), self.feature_vector_from_words(words)

    def bow_from_words(self, words: np.ndarray) -> BowVector:
        """The L1-normalised tf-idf BoW vector of an image given its features' word ids."""
        unique, counts = np.unique(np.asarray(words, dtype=np.int64), return_counts=True)
        weights = counts * self.idf[unique]
        total = weights.sum()
        weights = weights / total if total > 0 else weights
        return BowVector(words=unique.astype(np.int32), weights=weights.astype(np.float64))

    def feature_vector_from_words(self, words: np.ndarray) -> FeatureVector:
        """The direct index (node at ``direct_level`` -> feature indices) given word ids."""
        words = np.asarray(words, dtype=np.int64)
        if len(words) == 0:
            return FeatureVector(nodes=np.zeros(0, dtype=np.int32), features=())
        nodes = self.ancestor_at_level(self.word_nodes(words), self.direct_level)
        order = np.argsort(nodes, kind="stable")
        unique, starts = np.unique(nodes[order], return_index=True)
        return FeatureVector(nodes=unique, features=tuple(np.split(order, starts[1:])))

    @staticmethod
    def score(a: BowVector, b: BowVector) -> float:
        """DBoW2 L1 score in [0, 1]: ``1 - 0.5 * |a - b|_1`` (1 = identical)."""
        _, ia, ib = np.intersect1d(a.words, b.words, assume_unique=True, return_indices=True)
        va, vb = a.weights[ia], b.weights[ib]
        return float(-0.5 * np.sum(np.abs(va - vb) - np.abs(va) - np.abs(vb)))

    # --- storage ---------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays that :meth:`from_arrays` restores the vocabulary from."""
        return {"node_descriptors": self.node_descriptors, "children": self.children,
                "node_word": self.node_word, "idf": self.idf,
                "direct_level": np.array([self.direct_level], dtype=np.int32)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "Vocabulary":
        """The vocabulary saved by :meth:`to_arrays`."""
        return cls(node_descriptors=arrays["node_descriptors"], children=arrays["children"],
                   node_word=arrays["node_word"], idf=arrays["idf"],
                   direct_level=int(arrays["direct_level"][0]))

    def _check_shapes(self) -> None:
        n = len(self.node_descriptors)
        ok = (self.node_descriptors.shape == (n, DESCRIPTOR_BYTES) and self.node_descriptors.dtype == np.uint8
              and self.children.ndim == 2 and len(self.children) == n and self.node_word.shape == (n,)
              and self.idf.ndim == 1 and int(self.node_word.max(initial=-1)) + 1 == len(self.idf)
              and self.children.max(initial=-1) < n)
        if not ok:
            raise VocabularyError("inconsistent vocabulary arrays")
        self.children = self.children.astype(np.int32)
        self.node_word = self.node_word.astype(np.int32)


def depth_for(num_descriptors: int, *, k: int = 10, descriptors_per_word: int = 50) -> int:
    """Tree depth giving about ``descriptors_per_word`` training descriptors per word (2..6)."""
    wanted_words = max(num_descriptors / descriptors_per_word, k)
    return int(np.clip(math.ceil(math.log(wanted_words, k) - 1e-9), 2, 6))


@dataclass
class _TreeBuilder:
    """Grows the tree breadth-first, one k-majority clustering per node."""

    k: int
    max_samples: int
    iterations: int
    rng: np.random.Generator
    centres: list[np.ndarray] = field(default_factory=list)
    kids: list[list[int]] = field(default_factory=list)

    def grow(self, descriptors: np.ndarray, *, depth: int) -> None:
        self.centres, self.kids = [np.zeros(DESCRIPTOR_BYTES, np.uint8)], [[]]
        frontier = [(0, descriptors)]
        for _ in range(depth):
            next_frontier = []
            for node, members in frontier:
                for centre, subset in self._split(members):
                    child = self._add_node(node, centre)
                    if len(subset) > 1:
                        next_frontier.append((child, subset))
            frontier = next_frontier

    def _add_node(self, parent: int, centre: np.ndarray) -> int:
        self.centres.append(centre)
        self.kids.append([])
        self.kids[parent].append(len(self.centres) - 1)
        return len(self.centres) - 1

    def _split(self, members: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Cluster a node's descriptors into at most k (centre, members) groups."""
        unique = np.unique(members, axis=0) if len(members) <= 8 * self.k else members[:0]
        if 0 < len(unique) <= self.k:  # each distinct descriptor becomes its own leaf, as DBoW2 does
            labels = np.argmin(hamming(members, unique), axis=1)
            return [(unique[i], members[labels == i]) for i in range(len(unique))]
        sample = members if len(members) <= self.max_samples else \
            members[self.rng.choice(len(members), self.max_samples, replace=False)]
        centres = _kmajority(sample, k=self.k, iterations=self.iterations, rng=self.rng)
        labels = np.argmin(hamming(members, centres), axis=1)
        return [(centres[i], members[labels == i]) for i in range(len(centres)) if (labels == i).any()]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.centres)
        children = np.full((n, self.k), -1, dtype=np.int32)
        for node, kids in enumerate(self.kids):
            children[node, :len(kids)] = kids
        node_word = np.full(n, -1, dtype=np.int32)
        leaves = np.flatnonzero(children[:, 0] < 0)
        node_word[leaves] = np.arange(len(leaves), dtype=np.int32)
        return np.stack(self.centres).astype(np.uint8), children, node_word


def _kmajority(descriptors: np.ndarray, *, k: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """k centres of binary descriptors: k-means++ seeding, then assign / bitwise-majority rounds."""
    centres = _kmeanspp_seeds(descriptors, k=k, rng=rng)
    bits = np.unpackbits(descriptors, axis=1)
    labels = None
    for _ in range(iterations):
        new_labels = np.argmin(hamming(descriptors, centres), axis=1)
        if labels is not None and np.array_equal(new_labels, labels):
            break
        labels = new_labels
        for cluster in range(k):  # bitwise majority; boolean masks measured 20x faster than cumsum/BLAS here
            members = bits[labels == cluster]
            if len(members):
                centres[cluster] = np.packbits(members.sum(axis=0) * 2 > len(members))
    return centres


def _kmeanspp_seeds(descriptors: np.ndarray, *, k: int, rng: np.random.Generator) -> np.ndarray:
    seeds = [int(rng.integers(len(descriptors)))]
    nearest = hamming(descriptors, descriptors[seeds]).min(axis=1).astype(np.float64)
    for _ in range(1, k):
        weights = nearest**2
        total = weights.sum()
        pick = int(rng.choice(len(descriptors), p=weights / total)) if total > 0 else int(rng.integers(len(descriptors)))
        seeds.append(pick)
        nearest = np.minimum(nearest, hamming(descriptors, descriptors[[pick]])[:, 0])
    return descriptors[seeds].copy()


class KeyframeDatabase:
    """Inverted file: for every word, the keyframes containing it and the word's weight there.

    Queries run on a CSR copy of the inverted file (built on the first query after an :meth:`add`), so a
    query costs one vectorised pass over its words' postings, not one score per keyframe.
    """

    def __init__(self, num_words: int):
        self._num_words = num_words
        self._bows: dict[int, BowVector] = {}
        self._csr: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self._bows)

    def add(self, kf_id: int, bow: BowVector) -> None:
        """Index keyframe ``kf_id`` under each of its words."""
        if kf_id in self._bows:
            raise VocabularyError(f"keyframe {kf_id} is already in the database")
        self._bows[kf_id] = bow
        self._csr = None

    def bow(self, kf_id: int) -> BowVector:
        """The BoW vector stored for a keyframe."""
        return self._bows[kf_id]

    def words_shared(self, bow: BowVector) -> tuple[np.ndarray, np.ndarray]:
        """Keyframes sharing at least one word with ``bow`` and how many words each shares.

        Returns:
            (keyframe ids sorted ascending, shared word counts), both (m,) int64.
        """
        ids, counts, _ = self.query(bow)
        return ids, counts

    def scores(self, bow: BowVector, kf_ids: np.ndarray) -> np.ndarray:
        """L1 scores of ``bow`` against the given keyframes (0 for one sharing no word)."""
        ids, _, scores = self.query(bow)
        kf_ids = np.asarray(kf_ids, dtype=np.int64)
        out = np.zeros(len(kf_ids))
        if len(ids):
            at = np.minimum(np.searchsorted(ids, kf_ids), len(ids) - 1)
            hit = ids[at] == kf_ids
            out[hit] = scores[at[hit]]
        return out

    def query(self, bow: BowVector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keyframes sharing a word with ``bow``, the words each shares and its L1 score, in one pass (the
        L1 score of normalised vectors is the sum over shared words of the smaller weight).

        Returns:
            (keyframe ids sorted ascending (m,) int64, shared word counts (m,) int64, scores (m,) float64).
        """
        offsets, keyframes, weights = self._inverted()
        words = np.asarray(bow.words, dtype=np.int64)
        starts, lengths = offsets[words], offsets[words + 1] - offsets[words]
        total = int(lengths.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
        index = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(total)
        ids, inverse, counts = np.unique(keyframes[index], return_inverse=True, return_counts=True)
        common = np.minimum(np.repeat(np.asarray(bow.weights, dtype=np.float64), lengths), weights[index])
        return ids, counts.astype(np.int64), np.bincount(inverse, weights=common, minlength=len(ids))

    def _inverted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(offsets (W + 1,), keyframe ids, weights): the inverted file as CSR, word after word."""
        if self._csr is None:
            ids = list(self._bows)
            bows = [self._bows[i] for i in ids]
            words = np.concatenate([b.words for b in bows] or [np.zeros(0)]).astype(np.int64)
            keyframes = np.repeat(np.array(ids, dtype=np.int64), [len(b) for b in bows])
            weights = np.concatenate([b.weights for b in bows] or [np.zeros(0)]).astype(np.float64)
            order = np.argsort(words, kind="stable")
            self._csr = (np.searchsorted(words[order], np.arange(self._num_words + 1)), keyframes[order],
                         weights[order])
        return self._csr
