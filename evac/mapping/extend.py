"""Extending a map bundle with a new walk (a wing mapped later, a renovated corridor), without rebuilding it.

``extend_map(...)``:

1. the bundle is loaded and checked against the floorplan (another floor is refused) and its self-check;
2. keyframes of the new walk are selected with the map's ORB settings and quantised with the map's
   vocabulary (not retrained);
3. shared views place the walk in the map: each new keyframe is matched with the old keyframes its
   vocabulary vector retrieves, the matched old features' map points give 2D-3D pairs, and PnP RANSAC a
   pose; a similarity from the walk's device poses onto those poses (robust to outliers) places every new
   keyframe. A walk with too few such views is refused;
4. the new keyframes are matched with their neighbours in the walk and with the old keyframes near them;
   match tracks through an old map point add observations to it (a point of both walks), the others are
   triangulated with the poses held fixed and bundle-adjusted;
5. point statistics, the covisibility graph and the BoW index are recomputed over all keyframes, the new
   walk passes the self-check (:mod:`mapping.selfcheck`), and the bundle is written atomically as the next
   revision (``build.revision``, ``build.walks``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from evac import floorplan
from evac.core.camera import Camera, read_camera
from evac.core.errors import AlignmentError, EvacError
from evac.core.geometry import Similarity, project, umeyama
from evac.core.trajectory import read_tum
from evac.mapping import alignment as align
from evac.mapping.build import BuildConfig, build_config_of
from evac.mapping.bundle import MapBundle, load_bundle, save_bundle
from evac.mapping.frames import open_footage
from evac.mapping.keyframes import Keyframe, select_keyframes, verified_matches
from evac.mapping.points import covisibility_edges, representative_descriptors, viewing_geometry
from evac.mapping.selfcheck import MapCheckError, check_map, require_passed
from evac.mapping.tracks import Tracks, build_tracks
from evac.mapping.triangulation import bundle_adjust, triangulate_tracks, world_to_camera


class MapExtendError(EvacError):
    """A walk that cannot be added to a map."""


@dataclass(frozen=True, kw_only=True)
class ExtendConfig:
    """How a new walk is placed in the map and joined to it.

    Attributes:
        retrieved: old keyframes (best BoW scores) matched with each new keyframe to place it.
        min_pnp_inliers: 2D-3D inliers a new keyframe needs to count as a shared view.
        pnp_error_px: PnP RANSAC reprojection threshold (px).
        min_shared: shared views the walk needs to be placed.
        max_placement_m: median distance (m) between the placed device poses and the shared views' poses
            at which the placement is accepted.
        window: each new keyframe is matched with this many preceding new keyframes.
        near_m: and with the old keyframes within this distance (m) ...
        near_deg: ... whose optical axes differ by less than this (deg), the ``window`` nearest.
        pose_tolerance_s: a device pose counts for a keyframe within this time (s).
    """

    retrieved: int = 3
    min_pnp_inliers: int = 40
    pnp_error_px: float = 3.0
    min_shared: int = 5
    max_placement_m: float = 0.15
    window: int = 6
    near_m: float = 3.0
    near_deg: float = 60.0
    pose_tolerance_s: float = 0.02


@dataclass
class ExtendReport:
    """What an extension added (also the printed summary)."""

    out: Path
    revision: int
    keyframes_before: int
    keyframes_added: int
    points_before: int
    points_added: int
    observations_added: int
    shared_views: int
    placement_residual_m: float
    seconds: float
    selfcheck: dict


def extend_map(map_dir: str | Path, footage: str | Path, camera: str | Path, floorplan_path: str | Path, *,
               device_poses: str | Path, anchors: str | Path | None = None, out: str | Path | None = None,
               config: ExtendConfig = ExtendConfig(), progress: bool = True) -> ExtendReport:
    """Add a walk to a map bundle and write the next revision (to ``out``, by default over ``map_dir``).

    Raises:
        MapBundleError: the bundle is missing, corrupt or built for another floorplan.
        MapCheckError: the bundle did not pass its self-check, or the extended map fails it.
        MapExtendError: the walk shares too few views with the map, or its poses disagree with them.
    """
    started = time.perf_counter()
    plan = floorplan.load(floorplan_path)
    bundle = load_bundle(map_dir, floorplan=plan)
    require_passed(bundle.stats, map_dir)
    cam, frames = read_camera(camera), open_footage(footage)
    build = build_config_of({"build": bundle.build})[0] or BuildConfig()
    walk = select_keyframes(frames, camera=cam, orb=bundle.orb, policy=build.keyframes, progress=progress)
    if len(walk) < config.min_shared:
        raise MapExtendError(f"only {len(walk)} keyframes in {footage}: the footage is too short or featureless")
    stamps = np.array([k.timestamp for k in walk])
    found, raw = read_tum(device_poses).at(stamps, tolerance=config.pose_tolerance_s)
    if not found.all():
        raise MapExtendError(f"{device_poses}: no pose within {config.pose_tolerance_s} s of "
                             f"{int((~found).sum())} keyframe timestamps")
    database = bundle.keyframe_database()
    words = [bundle.vocabulary.words(k.features.descriptors) for k in walk]
    shared = {j: pose for j, k in enumerate(walk)
              if (pose := _shared_view(bundle, database, k, words[j], cam, config)) is not None}
    placement, residual = _placement(raw, shared, config, footage=footage)
    poses = placement.apply_poses(raw)
    extended, added = _joined(bundle, walk, words, poses, cam, build, config)
    wall = align.wall_check(extended.points_xyz, plan, build.alignment)
    anchor_rows = align.read_anchors(anchors) if anchors is not None else None
    check = check_map(poses[:, :3, 3], stamps, plan, wall_residual_m=wall.residual_m,
                      anchor_xy=None if anchor_rows is None else anchor_rows[:, 1:3],
                      anchor_timestamps=None if anchor_rows is None else frames.timestamps[
                          np.clip(anchor_rows[:, 0].astype(int), 0, len(frames) - 1)],
                      config=build.selfcheck)
    if not check.passed:
        raise MapCheckError(f"the extended map failed its self-check, nothing written: {'; '.join(check.failures)}")
    revision = int(bundle.build.get("revision", 1)) + 1
    first = {"footage": bundle.build.get("footage"), "keyframes": bundle.num_keyframes}
    walks = list(bundle.build.get("walks", [first]))
    walks.append({"footage": str(footage), "keyframes": len(walk), "shared_views": len(shared),
                  "placement_residual_m": residual})
    extended.build = {**bundle.build, "revision": revision, "walks": walks}
    extended.stats = {**bundle.stats, "alignment_residual_m": wall.residual_m, "selfcheck": check.summary(),
                      "extend_seconds": time.perf_counter() - started}
    written = save_bundle(extended, out if out is not None else map_dir)
    return ExtendReport(out=written, revision=revision, keyframes_before=bundle.num_keyframes,
                        keyframes_added=len(walk), points_before=bundle.num_points,
                        points_added=extended.num_points - bundle.num_points, observations_added=added,
                        shared_views=len(shared), placement_residual_m=residual,
                        seconds=time.perf_counter() - started, selfcheck=check.summary())


def _shared_view(bundle: MapBundle, database, keyframe: Keyframe, words: np.ndarray, camera: Camera,
                 config: ExtendConfig) -> np.ndarray | None:
    """The map pose (camera-to-world) of a new keyframe from the old keyframes it retrieves, or None."""
    bow = bundle.vocabulary.bow_from_words(words)
    ids, _ = database.words_shared(bow)
    if len(ids) == 0:
        return None
    best = ids[np.argsort(-database.scores(bow, ids))[:config.retrieved]]
    image_xy, world_xyz = [], []
    for old in best.tolist():
        pairs = verified_matches(keyframe.features, bundle.keyframe_features(old))
        points = bundle.feature_point[bundle.keyframe_slice(old)][pairs[:, 1]] if len(pairs) else np.zeros(0, int)
        has = points >= 0
        image_xy.append(keyframe.features.xy[pairs[has, 0]])
        world_xyz.append(bundle.points_xyz[points[has]])
    image_xy, world_xyz = np.concatenate(image_xy), np.concatenate(world_xyz)
    if len(image_xy) < config.min_pnp_inliers:
        return None
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(world_xyz.astype(np.float64), image_xy.astype(np.float64),
                                                 camera.K, None, reprojectionError=config.pnp_error_px,
                                                 iterationsCount=200, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inliers is None or len(inliers) < config.min_pnp_inliers:
        return None
    inliers = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(world_xyz[inliers].astype(np.float64), image_xy[inliers].astype(np.float64),
                                      camera.K, None, rvec, tvec)
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3], cam_from_world[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return np.linalg.inv(cam_from_world)


def _placement(raw: np.ndarray, shared: dict[int, np.ndarray], config: ExtendConfig, *, footage
               ) -> tuple[Similarity, float]:
    """The similarity taking the walk's device poses onto its shared views' map poses, and its median residual."""
    if len(shared) < config.min_shared:
        raise MapExtendError(f"the walk {footage} shares too few views with the map: {len(shared)} of {len(raw)} "
                             f"keyframes could be placed in it (need {config.min_shared}); record it from a place "
                             "the map already covers")
    index = np.array(sorted(shared))
    source, target = raw[index, :3, 3], np.stack([shared[i] for i in index])[:, :3, 3]
    keep = np.ones(len(index), dtype=bool)
    try:
        for _ in range(3):  # refit on the views that agree: a wrong PnP pose is an outlier
            fit = umeyama(source[keep], target[keep], with_scale=False)
            error = np.linalg.norm(fit.apply_points(source) - target, axis=1)
            keep = error <= max(3 * float(np.median(error[keep])), config.max_placement_m)
    except AlignmentError as err:
        raise MapExtendError(f"the walk {footage} cannot be placed in the map: {err}") from None
    residual = float(np.median(error[keep]))
    if keep.sum() < config.min_shared or residual > config.max_placement_m:
        raise MapExtendError(f"the walk {footage} disagrees with the map: its device poses fit the {len(index)} "
                             f"shared views to {residual:.2f} m (median; limit {config.max_placement_m} m)")
    return fit, residual


def _joined(bundle: MapBundle, walk: list[Keyframe], words: list[np.ndarray], poses: np.ndarray, camera: Camera,
            build: BuildConfig, config: ExtendConfig) -> tuple[MapBundle, int]:
    """The bundle with the new keyframes, their points and observations; and the observations added to old points."""
    old_f = bundle.num_features
    sizes = [len(k.features) for k in walk]
    offsets = np.concatenate([bundle.keyframe_offsets, old_f + np.cumsum(sizes)]).astype(np.int64)
    cat = lambda name, new: np.concatenate([getattr(bundle, name), *new])  # noqa: E731
    xy = cat("feature_xy", [k.features.xy for k in walk])
    octave = cat("feature_octave", [k.features.octave for k in walk])
    angle = cat("feature_angle", [k.features.angle for k in walk])
    descriptors = cat("feature_descriptors", [k.features.descriptors for k in walk])
    all_poses = np.concatenate([bundle.keyframe_poses, poses])
    feature_keyframe = np.repeat(np.arange(len(all_poses)), np.diff(offsets))
    matches = _matches(bundle, walk, poses, offsets, config)
    tracks = build_tracks(matches, feature_keyframe)
    feature_point = np.concatenate([bundle.feature_point, np.full(len(xy) - old_f, -1, dtype=np.int64)])
    fresh, joined = _attach_to_old_points(tracks, feature_point, old_f)
    added = _keep_consistent(joined, feature_point, xy, feature_keyframe, bundle.points_xyz, all_poses, camera,
                             build.triangulation.max_error_px)
    cloud = triangulate_tracks(fresh, xy, feature_keyframe, all_poses, camera, build.triangulation)
    if len(cloud.xyz):
        cloud, _, _ = bundle_adjust(cloud, xy, feature_keyframe, offsets, all_poses, camera, build.triangulation)
    feature_point[cloud.obs_feature] = cloud.obs_point + bundle.num_points
    xyz = np.concatenate([bundle.points_xyz, cloud.xyz])
    obs_feature = np.flatnonzero(feature_point >= 0)
    obs_point, obs_keyframe = feature_point[obs_feature], feature_keyframe[obs_feature]
    normals, ranges = viewing_geometry(xyz, obs_point, obs_keyframe, octave[obs_feature], all_poses[:, :3, 3],
                                       scale_factor=bundle.orb.scale_factor, nlevels=bundle.orb.nlevels)
    extended = MapBundle(
        camera=bundle.camera, orb=bundle.orb, keyframe_poses=all_poses,
        keyframe_timestamps=np.concatenate([bundle.keyframe_timestamps, [k.timestamp for k in walk]]),
        keyframe_offsets=offsets, feature_xy=xy, feature_octave=octave, feature_angle=angle,
        feature_descriptors=descriptors, feature_point=feature_point,
        feature_word=np.concatenate([bundle.feature_word, *words]), points_xyz=xyz,
        point_descriptors=representative_descriptors(len(xyz), obs_point, obs_feature, descriptors),
        point_normals=normals, point_distance_range=ranges, covisibility=covisibility_edges(obs_point, obs_keyframe),
        vocabulary=bundle.vocabulary, floorplan_checksum=bundle.floorplan_checksum, alignment=bundle.alignment)
    return extended, added


def _matches(bundle: MapBundle, walk: list[Keyframe], poses: np.ndarray, offsets: np.ndarray,
             config: ExtendConfig) -> np.ndarray:
    """Verified matches (global feature pairs) of each new keyframe with its preceding new ones and the old
    keyframes near it."""
    old_k = bundle.num_keyframes
    old_centres, old_axes = bundle.keyframe_poses[:, :3, 3], bundle.keyframe_poses[:, :3, 2]
    found = []
    for j, keyframe in enumerate(walk):
        distance = np.linalg.norm(old_centres - poses[j, :3, 3], axis=1)
        similar = (distance <= config.near_m) & (old_axes @ poses[j, :3, 2] >= np.cos(np.radians(config.near_deg)))
        near = np.flatnonzero(similar)[np.argsort(distance[similar])][:config.window]
        partners = [(old, bundle.keyframe_features(int(old))) for old in near]
        partners += [(old_k + i, walk[i].features) for i in range(max(0, j - config.window), j)]
        for other, features in partners:
            pairs = verified_matches(features, keyframe.features)
            if len(pairs):
                found.append(pairs + [offsets[other], offsets[old_k + j]])
    return np.concatenate(found) if found else np.zeros((0, 2), dtype=np.int64)


def _attach_to_old_points(tracks: Tracks, feature_point: np.ndarray, old_features: int) -> tuple[Tracks, np.ndarray]:
    """Give the new features of tracks through an old map point that point (in ``feature_point``); return the
    tracks with no old point (to triangulate) and the features given an old point."""
    point = feature_point[tracks.feature]
    best = np.full(tracks.count, -1, dtype=np.int64)
    has = point >= 0
    best[tracks.track[has]] = point[has]  # one of the track's old points (tracks rarely hold two)
    joins = (best[tracks.track] >= 0) & (tracks.feature >= old_features)
    feature_point[tracks.feature[joins]] = best[tracks.track[joins]]
    free = best[tracks.track] < 0
    _, renumbered = np.unique(tracks.track[free], return_inverse=True)
    fresh = Tracks(track=renumbered.astype(np.int64), feature=tracks.feature[free],
                   count=int(renumbered.max()) + 1 if free.any() else 0)
    return fresh, tracks.feature[joins]


def _keep_consistent(joined: np.ndarray, feature_point: np.ndarray, xy: np.ndarray, feature_keyframe: np.ndarray,
                     points_xyz: np.ndarray, poses: np.ndarray, camera: Camera, max_error_px: float) -> int:
    """Drop the new observations of old points that reproject further than ``max_error_px``; return those kept."""
    if len(joined) == 0:
        return 0
    extrinsics = world_to_camera(poses)[feature_keyframe[joined]]
    pixels, depth = project(camera, extrinsics, points_xyz[feature_point[joined]])
    bad = (np.linalg.norm(pixels - xy[joined], axis=1) > max_error_px) | (depth <= 0)
    feature_point[joined[bad]] = -1
    return int((~bad).sum())
