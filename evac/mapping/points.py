"""Per-map-point statistics (ORB-SLAM ``MapPoint``) and the covisibility graph (``KeyFrame::UpdateConnections``).

All functions work on flat arrays: observation ``o`` says point ``obs_point[o]`` is seen by
keyframe ``obs_keyframe[o]`` as feature ``obs_feature[o]`` (global feature index).
"""

from __future__ import annotations

import numpy as np

from evac.mapping.features import hamming

MIN_COVISIBLE_POINTS = 15


def representative_descriptors(point_count: int, obs_point: np.ndarray, obs_feature: np.ndarray,
                               descriptors: np.ndarray) -> np.ndarray:
    """Each point's descriptor with least median Hamming distance to its other observations.

    Arguments:
        point_count: number of points P.
        obs_point, obs_feature: (O,) observation arrays.
        descriptors: (F, 32) uint8 descriptors of all features.
    Returns:
        (P, 32) uint8 (zeros for a point without observations).
    """
    out = np.zeros((point_count, descriptors.shape[1]), dtype=np.uint8)
    order = np.argsort(obs_point, kind="stable")
    points, starts = np.unique(obs_point[order], return_index=True)
    for point, features in zip(points, np.split(obs_feature[order], starts[1:])):
        candidates = descriptors[features]
        if len(candidates) <= 2:
            out[point] = candidates[0]
            continue
        out[point] = candidates[np.argmin(np.median(hamming(candidates, candidates), axis=1))]
    return out


def viewing_geometry(points_xyz: np.ndarray, obs_point: np.ndarray, obs_keyframe: np.ndarray,
                     obs_octave: np.ndarray, keyframe_centres: np.ndarray, *, scale_factor: float,
                     nlevels: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean viewing direction and scale-invariance distance range of every point.

    As ORB-SLAM's ``MapPoint::UpdateNormalAndDepth``: the normal is the mean of the unit
    vectors from the observing cameras to the point; the range comes from the first
    (reference) observation: ``max = dist * scale**octave``, ``min = max / scale**(nlevels-1)``.

    Returns:
        (normals (P, 3) unit vectors, distance_range (P, 2) as (min, max) metres).
    """
    rays = points_xyz[obs_point] - keyframe_centres[obs_keyframe]
    units = rays / np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    sums = np.zeros_like(points_xyz, dtype=np.float64)
    np.add.at(sums, obs_point, units)
    normals = sums / np.maximum(np.linalg.norm(sums, axis=1, keepdims=True), 1e-12)
    first = np.full(len(points_xyz), -1, dtype=np.int64)
    order = np.argsort(obs_keyframe, kind="stable")[::-1]  # last write wins -> earliest keyframe
    first[obs_point[order]] = order
    reference = np.maximum(first, 0)
    distance = np.linalg.norm(rays[reference], axis=1)
    max_distance = distance * scale_factor ** obs_octave[reference].astype(float)
    min_distance = max_distance / scale_factor ** (nlevels - 1)
    return normals, np.stack([min_distance, max_distance], axis=1)


def covisibility_edges(obs_point: np.ndarray, obs_keyframe: np.ndarray, *,
                       min_shared: int = MIN_COVISIBLE_POINTS) -> np.ndarray:
    """Keyframe pairs sharing at least ``min_shared`` points.

    Returns:
        (E, 3) int64 rows ``(i, j, shared)`` with i < j, sorted by (i, j).
    """
    pairs = np.unique(np.stack([obs_point, obs_keyframe], axis=1), axis=0)
    order = np.argsort(pairs[:, 0], kind="stable")
    _, starts = np.unique(pairs[order, 0], return_index=True)
    edges = []
    for keyframes in np.split(pairs[order, 1], starts[1:]):
        if len(keyframes) > 1:
            i, j = np.triu_indices(len(keyframes), k=1)
            edges.append(np.stack([keyframes[i], keyframes[j]], axis=1))
    if not edges:
        return np.zeros((0, 3), dtype=np.int64)
    both = np.sort(np.concatenate(edges), axis=1)
    unique, counts = np.unique(both, axis=0, return_counts=True)
    keep = counts >= min_shared
    return np.concatenate([unique[keep], counts[keep, None]], axis=1).astype(np.int64)
