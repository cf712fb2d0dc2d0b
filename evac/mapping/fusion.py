"""Map-point fusion: every triangulated point searched for in the keyframes near those that see it.

Tracks from pairwise matches only reach the keyframes a keyframe was matched with (its sequential
window and a few retrieved revisits), so a wall seen on two passes, or from both ends of a corridor,
becomes several points of two or three views each, some with little parallax. As ORB-SLAM's
``ORBmatcher::Fuse`` and ``SearchByProjection`` (Mur-Artal and Tardos, "ORB-SLAM2", T-RO 2017), each
point is projected into the keyframes standing near and facing like the ones that see it; a feature
within a few pixels of the projection, at the predicted pyramid level and with a close descriptor,
becomes a new observation of the point, or, when another point already owns it, the two points merge.
The result is a set of longer tracks, triangulated afresh by :func:`triangulate_tracks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from evac.core.camera import Camera
from evac.core.geometry import project
from evac.core.progress import progress_bar
from evac.mapping.features import OrbConfig, hamming_pairs
from evac.mapping.points import representative_descriptors, viewing_geometry
from evac.mapping.tracks import Tracks
from evac.mapping.triangulation import PointCloud, world_to_camera


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """Which keyframes a point is searched in and when a feature is taken (ORB-SLAM's rules where named;
    the keyframe radius and turn this project's, set once and checked on the tuning floors).

    Attributes:
        enabled: fuse at all (False: the tracks of the pairwise matches, as before fusion).
        radius_m: a keyframe is searched for the points of the keyframes whose centres lie this close.
        max_turn_deg: ... and whose optical axes are at most this far apart.
        radius_px: search radius around the projection at pyramid level 0, scaled by the level's scale
            (ORB-SLAM's ``Fuse`` uses 3).
        max_hamming: largest descriptor distance of a taken feature (ORB-SLAM's ``TH_LOW`` 50).
        max_view_angle_deg: largest angle between the viewing ray and the point's mean viewing direction
            (ORB-SLAM's 60).
        margin_px: projections this close to the image border are not searched.
    """

    enabled: bool = True
    radius_m: float = 4.0
    max_turn_deg: float = 60.0
    radius_px: float = 3.0
    max_hamming: int = 50
    max_view_angle_deg: float = 60.0
    margin_px: float = 2.0


@dataclass(frozen=True)
class FusionStats:
    """What fusion did: observations added, points merged into others, and the views per point."""

    added: int
    merged: int
    views_before: float
    views_after: float

    def summary(self) -> dict:
        """JSON-ready numbers (the build's ``stats.fusion``)."""
        return {"observations_added": self.added, "points_merged": self.merged,
                "mean_views_before": round(self.views_before, 3), "mean_views_after": round(self.views_after, 3)}


def fuse(cloud: PointCloud, feature_xy: np.ndarray, feature_octave: np.ndarray, feature_descriptors: np.ndarray,
         keyframe_offsets: np.ndarray, poses: np.ndarray, registered: np.ndarray, camera: Camera, orb: OrbConfig,
         config: FusionConfig = FusionConfig(), *, progress: bool = True) -> tuple[Tracks, FusionStats]:
    """Longer tracks of the cloud's points: their observations plus those found by projection, merged
    points joined (one observation per keyframe and track).

    Arguments:
        cloud: triangulated points with their observations (global feature ids).
        feature_xy, feature_octave, feature_descriptors: all keyframes' features (undistorted pixels).
        keyframe_offsets: keyframe ``k`` owns features ``keyframe_offsets[k]:keyframe_offsets[k + 1]``.
        poses: (K, 4, 4) camera-to-world poses of all keyframes (only ``registered`` ones are used).
        registered: keyframes with a pose.
        camera, orb: the keyframes' camera and ORB pyramid (scale factor, levels).
    """
    feature_keyframe = np.repeat(np.arange(len(keyframe_offsets) - 1), np.diff(keyframe_offsets))
    obs_keyframe = feature_keyframe[cloud.obs_feature]
    descriptors = representative_descriptors(len(cloud.xyz), cloud.obs_point, cloud.obs_feature, feature_descriptors)
    normals, ranges = viewing_geometry(cloud.xyz, cloud.obs_point, obs_keyframe, feature_octave[cloud.obs_feature],
                                       poses[:, :3, 3], scale_factor=orb.scale_factor, nlevels=orb.nlevels)
    owner = np.full(len(feature_xy), -1, dtype=np.int64)
    owner[cloud.obs_feature] = cloud.obs_point
    by_keyframe = np.argsort(obs_keyframe, kind="stable")
    starts = np.searchsorted(obs_keyframe[by_keyframe], np.arange(len(keyframe_offsets)))
    seen_by = [cloud.obs_point[by_keyframe[starts[k]:starts[k + 1]]] for k in range(len(keyframe_offsets) - 1)]
    extrinsics = world_to_camera(poses)
    added, merges = [], []
    for k, near in progress_bar(list(_nearby_keyframes(poses, registered, config)), show=progress, desc="fusion",
                                unit="keyframe"):
        candidates = np.setdiff1d(np.concatenate([seen_by[n] for n in near] + [seen_by[k][:0]]), seen_by[k])
        point, feature = _search(k, candidates, cloud.xyz, normals, ranges, descriptors, feature_xy, feature_octave,
                                 feature_descriptors, keyframe_offsets, extrinsics[k], poses[k, :3, 3], camera, orb,
                                 config)
        free = owner[feature] < 0
        added.append(np.stack([point[free], feature[free]], axis=1))
        merges.append(np.stack([point[~free], owner[feature[~free]]], axis=1))
    added = np.concatenate(added) if added else np.zeros((0, 2), dtype=np.int64)
    merges = np.concatenate(merges) if merges else np.zeros((0, 2), dtype=np.int64)
    tracks = _joined(cloud, added, merges, feature_xy, feature_keyframe, extrinsics, camera)
    stats = FusionStats(added=len(added), merged=len(cloud.xyz) - tracks.count,
                        views_before=len(cloud.obs_point) / max(len(cloud.xyz), 1),
                        views_after=len(tracks.track) / max(tracks.count, 1))
    return tracks, stats


def _nearby_keyframes(poses: np.ndarray, registered: np.ndarray, config: FusionConfig):
    """(keyframe, the other registered keyframes within ``radius_m`` and ``max_turn_deg``) for each one."""
    centres, axes = poses[registered, :3, 3], poses[registered, :3, 2]
    tree = cKDTree(centres)
    cos_turn = np.cos(np.radians(config.max_turn_deg))
    for i, near in enumerate(tree.query_ball_point(centres, r=config.radius_m)):
        near = np.asarray(near, dtype=np.int64)
        near = near[(near != i) & (axes[near] @ axes[i] >= cos_turn)]
        yield int(registered[i]), registered[near]


def _search(k: int, candidates: np.ndarray, xyz: np.ndarray, normals: np.ndarray, ranges: np.ndarray,
            descriptors: np.ndarray, feature_xy: np.ndarray, feature_octave: np.ndarray,
            feature_descriptors: np.ndarray, keyframe_offsets: np.ndarray, extrinsic: np.ndarray, centre: np.ndarray,
            camera: Camera, orb: OrbConfig, config: FusionConfig) -> tuple[np.ndarray, np.ndarray]:
    """(points, global features) of keyframe ``k`` matched to the candidate points by projection, one
    point per feature (the closest descriptor wins)."""
    empty = np.zeros(0, dtype=np.int64)
    if len(candidates) == 0:
        return empty, empty
    pixels, depth = project(camera, extrinsic, xyz[candidates])
    rays = xyz[candidates] - centre
    distance = np.linalg.norm(rays, axis=1)
    facing = np.sum(rays * normals[candidates], axis=1) >= np.cos(np.radians(config.max_view_angle_deg)) * distance
    inside = (depth > 0) & (pixels[:, 0] >= config.margin_px) & (pixels[:, 1] >= config.margin_px) & \
        (pixels[:, 0] < camera.width - config.margin_px) & (pixels[:, 1] < camera.height - config.margin_px)
    in_range = (distance >= 0.8 * ranges[candidates, 0]) & (distance <= 1.2 * ranges[candidates, 1])
    keep = facing & inside & in_range
    candidates, pixels, distance = candidates[keep], pixels[keep], distance[keep]
    if len(candidates) == 0:
        return empty, empty
    log_scale = np.log(orb.scale_factor)
    level = np.clip(np.ceil(np.log(ranges[candidates, 1] / distance) / log_scale), 0, orb.nlevels - 1).astype(int)
    start, stop = keyframe_offsets[k], keyframe_offsets[k + 1]
    found = cKDTree(feature_xy[start:stop]).query_ball_point(pixels, r=config.radius_px * orb.scale_factor ** level)
    lengths = np.fromiter((len(f) for f in found), dtype=np.int64, count=len(found))
    if lengths.sum() == 0:
        return empty, empty
    projection = np.repeat(np.arange(len(found)), lengths)
    feature = start + np.concatenate([np.asarray(f, dtype=np.int64) for f in found if f])
    levels_ok = np.abs(feature_octave[feature].astype(int) - level[projection]) <= 1
    projection, feature = projection[levels_ok], feature[levels_ok]
    distance_bits = hamming_pairs(descriptors[candidates[projection]], feature_descriptors[feature])
    close = distance_bits <= config.max_hamming
    projection, feature, distance_bits = projection[close], feature[close], distance_bits[close]
    order = np.lexsort((distance_bits, projection))  # each point's closest feature ...
    first = order[np.unique(projection[order], return_index=True)[1]]
    order = first[np.lexsort((distance_bits[first], feature[first]))]  # ... and each feature's closest point
    best = order[np.unique(feature[order], return_index=True)[1]]
    return candidates[projection[best]], feature[best]


def _joined(cloud: PointCloud, added: np.ndarray, merges: np.ndarray, feature_xy: np.ndarray,
            feature_keyframe: np.ndarray, extrinsics: np.ndarray, camera: Camera) -> Tracks:
    """Tracks of the merged points with the added observations; where a track holds two features of one
    keyframe, the one projecting closest to the track's best-observed point stays."""
    count = len(cloud.xyz)
    graph = coo_matrix((np.ones(len(merges)), (merges[:, 0], merges[:, 1])), shape=(count, count))
    _, label = connected_components(graph, directed=False)
    point = np.concatenate([cloud.obs_point, added[:, 0]])
    feature = np.concatenate([cloud.obs_feature, added[:, 1]])
    views = np.bincount(point, minlength=count)
    representative = np.full(label.max() + 1, -1, dtype=np.int64)
    by_views = np.argsort(views, kind="stable")  # last write wins: the member with the most views
    representative[label[by_views]] = by_views
    track = label[point]
    pixels, _ = project(camera, extrinsics[feature_keyframe[feature]], cloud.xyz[representative[track]])
    error = np.linalg.norm(pixels - feature_xy[feature], axis=1)
    keyframe = feature_keyframe[feature]
    order = np.lexsort((error, keyframe, track))
    _, first = np.unique(np.stack([track[order], keyframe[order]], axis=1), axis=0, return_index=True)
    keep = np.sort(order[first])
    keep = keep[np.argsort(track[keep], kind="stable")]
    _, dense = np.unique(track[keep], return_inverse=True)
    return Tracks(track=dense.astype(np.int64), feature=feature[keep].astype(np.int64),
                  count=int(dense.max()) + 1 if len(dense) else 0)
