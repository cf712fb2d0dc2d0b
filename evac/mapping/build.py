"""The map-building pipeline: footage -> keyframes -> matches -> tracks -> points -> aligned bundle.

``main(...)`` takes paths (hloc style) and runs the steps of the sibling modules:
:mod:`mapping.keyframes` (selection), :mod:`mapping.tracks` (pairs, matches, tracks),
:mod:`mapping.triangulation` (known poses) or :mod:`mapping.sfm` (no poses; then
:mod:`mapping.priors`),
:mod:`mapping.alignment` (floorplan frame), :mod:`mapping.points` (per-point statistics,
covisibility), :mod:`mapping.bundle` (on disk), :mod:`mapping.plot` (overview PNG).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evac import floorplan
from evac.core.camera import Camera, read_camera
from evac.core.confs import ConfigError, from_dict, to_dict
from evac.core.geometry import Similarity
from evac.core.errors import EvacError
from evac.core.trajectory import Trajectory, read_kapture, read_tum, write_tum
from evac.mapping import alignment as align
from evac.mapping.bundle import MapBundle, save_bundle
from evac.mapping.colmap import model_poses
from evac.mapping.features import OrbConfig
from evac.mapping.frames import named_poses, open_footage
from evac.mapping.fusion import FusionConfig, fuse
from evac.mapping.keyframes import Keyframe, KeyframePolicy, keyframes_at, select_keyframes
from evac.mapping.points import covisibility_edges, representative_descriptors, viewing_geometry
from evac.mapping.priors import PriorConfig, adjust_with_position_priors
from evac.mapping.selfcheck import MapCheckError, SelfCheck, SelfCheckConfig, check_map
from evac.mapping.sfm import SfmConfig, reconstruct_without_poses
from evac.mapping.tracks import PairConfig, Tracks, build_tracks, candidate_pairs, match_pairs
from evac.mapping.triangulation import PointCloud, TriangulationConfig, bundle_adjust, triangulate_tracks
from evac.mapping.vocabulary import KeyframeDatabase, Vocabulary


class MapBuildError(EvacError):
    """Footage or inputs from which no map can be built."""


@dataclass(frozen=True, kw_only=True)
class BuildConfig:
    """All parameters of a build (stored in the bundle's manifest, shown by ``evac map info``; presets in
    :data:`BUILD_CONFS`).

    Attributes:
        orb: ORB detector of the keyframes (also the queries' default in localization).
        keyframes: when a frame becomes a keyframe (overlap with the reference, parallax in px, gaps in frames).
        pairs: which keyframe pairs are matched (sequential window, BoW-retrieved revisits) and kept.
        triangulation: point acceptance (reprojection px, views, ray angle deg, depth m) and bundle adjustment.
        fusion: points searched for by projection in nearby keyframes, merged and extended (ORB-SLAM's fuse).
        sfm: structure from motion when there are no device poses (pycolmap).
        priors: the position-prior bundle adjustment of SfM poses placed by anchors.
        alignment: floor plane, height levelling and wall ICP of the map-to-floorplan alignment.
        vocabulary_k: branching factor of the vocabulary tree trained on the keyframes' descriptors.
        fps: frame rate assumed for an image folder without timestamps (frames/s).
        pose_tolerance_s: a device pose counts for a keyframe when its timestamp is this close (s).
        anchor_gap_s: with SfM, an anchor is used only within this time (s) of a registered keyframe.
        selfcheck: the limits the finished map must keep to be written (:mod:`mapping.selfcheck`).
    """

    orb: OrbConfig = OrbConfig()
    keyframes: KeyframePolicy = KeyframePolicy()
    pairs: PairConfig = PairConfig()
    triangulation: TriangulationConfig = TriangulationConfig()
    fusion: FusionConfig = FusionConfig()
    sfm: SfmConfig = SfmConfig()
    priors: PriorConfig = PriorConfig()
    alignment: align.MapAlignmentConfig = align.MapAlignmentConfig()
    vocabulary_k: int = 10
    fps: float = 30.0
    pose_tolerance_s: float = 0.02
    anchor_gap_s: float = 1.0
    selfcheck: SelfCheckConfig = SelfCheckConfig()


BUILD_CONFS: dict[str, BuildConfig] = {
    # The configuration the README's mapping figures were measured with.
    "default": BuildConfig(),
    # A quicker map for trials: each keyframe matched with its 3 predecessors (not 6) and 1 retrieved
    # revisit (not 3), 20 bundle-adjustment iterations (not 50); the same keyframes, features and
    # vocabulary. On the small floor's 40 s test clip with device poses (2.5 fps, 480 x 360): 4.8 s
    # instead of 6.1 s (matching 1.0 s instead of 2.1 s), the same 46 keyframes, 6,177 points instead of
    # 6,176, median keyframe error 1.2 cm (1.3 cm). Without device poses (SfM) not measured: fewer
    # pairs may register fewer keyframes.
    "fast": BuildConfig(pairs=PairConfig(window=3, retrieved=1),
                        triangulation=TriangulationConfig(ba_iterations=20)),
}
"""Named :class:`BuildConfig` presets (``evac map build --conf``)."""


@dataclass
class FlatFeatures:
    """All keyframes' features concatenated; keyframe ``k`` owns ``offsets[k]:offsets[k+1]``."""

    offsets: np.ndarray
    xy: np.ndarray
    octave: np.ndarray
    angle: np.ndarray
    descriptors: np.ndarray
    keyframe: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.keyframe = np.repeat(np.arange(len(self.offsets) - 1), np.diff(self.offsets))

    @classmethod
    def of(cls, keyframes: list[Keyframe]) -> "FlatFeatures":
        """Concatenate the keyframes' features."""
        sizes = [len(k.features) for k in keyframes]
        return cls(offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                   xy=np.concatenate([k.features.xy for k in keyframes]),
                   octave=np.concatenate([k.features.octave for k in keyframes]),
                   angle=np.concatenate([k.features.angle for k in keyframes]),
                   descriptors=np.concatenate([k.features.descriptors for k in keyframes]))


@dataclass
class BuildReport:
    """What a build produced (also the printed summary)."""

    out: Path
    keyframes: int
    map_points: int
    mean_reprojection_px: float
    alignment_residual_m: float
    build_seconds: float
    frames: int
    selfcheck: dict = field(default_factory=dict)
    floor_shift_m: float = 0.0
    warnings: tuple[str, ...] = ()
    plot: Path | None = None


def main(footage: str | Path, camera: str | Path | Camera, floorplan_path: str | Path, out: str | Path, *,
         device_poses: str | Path | None = None, poses_kapture: str | Path | None = None,
         anchors: str | Path | None = None, gravity_aligned: bool = False, floor_height_m: float | None = None,
         keyframe_frames: np.ndarray | None = None, placement: Similarity | None = None,
         config: BuildConfig = BuildConfig(), conf: str | None = None, plot: bool = True,
         progress: bool = True) -> BuildReport:
    """Build a map bundle from footage and write it to ``out``.

    Arguments:
        footage: video file or image folder.
        camera: intrinsics (a file :func:`read_camera` reads, or the :class:`Camera`).
        floorplan_path: floorplan YAML the map is aligned to.
        out: bundle folder to write (replaced atomically).
        device_poses: TUM poses of the recording device per frame (known-pose triangulation), or a COLMAP
            model folder (its image poses, placed by the anchors like structure from motion's); structure
            from motion when None.
        poses_kapture: a kapture folder whose image poses are the device poses (instead of ``device_poses``).
        anchors: CSV ``frame,x,y`` of floorplan positions at some frames.
        gravity_aligned: the device poses are metric with z up against gravity (motion capture, a VIO
            tracker's world): their up and height are kept (no levelling by the cameras, no floor detection).
        floor_height_m: z of the floor in the device poses' frame: the map is shifted by its negative
            instead of detecting the floor.
        keyframe_frames: footage frames to make the keyframes (e.g. a COLMAP model's images) instead of choosing.
        placement: a similarity taking the COLMAP model's poses into the floorplan frame (heights kept; instead of
            anchors).
        config: build parameters (e.g. ``resolve(BUILD_CONFS, name, overrides_yaml)``).
        conf: the preset's name and override file, recorded in the manifest with the config.
        plot: write ``out/overview.png``.
        progress: progress bars on stderr (drawn only on a terminal, see :mod:`evac.core.progress`).
    Returns:
        The :class:`BuildReport`.
    """
    started = time.perf_counter()
    cam = camera if isinstance(camera, Camera) else read_camera(camera)
    plan, frames = floorplan.load(floorplan_path), open_footage(footage, fps=config.fps)
    anchor_rows = align.read_anchors(anchors) if anchors is not None else None
    all_anchors = anchor_rows
    if device_poses is not None and poses_kapture is not None:
        raise MapBuildError("give the device poses once: --device-poses or --poses-kapture")
    trajectory = None if poses_kapture is None else \
        named_poses(frames, read_kapture(poses_kapture), source=poses_kapture)
    device_poses = device_poses if poses_kapture is None else poses_kapture
    if anchor_rows is None and device_poses is None:
        raise MapBuildError("without --device-poses the map's scale and place are unknown: give --anchors")
    colmap = device_poses is not None and trajectory is None and Path(device_poses).is_dir()
    metric = device_poses is not None and not colmap
    if gravity_aligned and not metric:
        raise MapBuildError("gravity-aligned poses are device poses: give --device-poses as a TUM trajectory")
    if colmap and anchor_rows is None and placement is None:
        raise MapBuildError(f"{device_poses}: a COLMAP model's poses have their own origin, heading, up and scale: "
                            "give --anchors to place them")
    if anchor_rows is not None and (anchor_rows[:, 0].min() < 0 or anchor_rows[:, 0].max() >= len(frames)):
        raise MapBuildError(f"anchor frames must lie in 0..{len(frames) - 1}")
    laps = _Laps()
    keyframes = select_keyframes(frames, camera=cam, orb=config.orb, policy=config.keyframes, progress=progress) \
        if keyframe_frames is None else keyframes_at(frames, keyframe_frames, camera=cam, orb=config.orb,
                                                     progress=progress)
    laps.lap("keyframes")
    if len(keyframes) < 3:
        raise MapBuildError(f"only {len(keyframes)} keyframes in {footage}: the footage is too short or featureless")
    flat = FlatFeatures.of(keyframes)
    vocabulary = Vocabulary.train(flat.descriptors, image_ids=flat.keyframe, k=config.vocabulary_k)
    words = vocabulary.words(flat.descriptors)
    laps.lap("vocabulary")
    bows = [vocabulary.bow_from_words(words[flat.offsets[k]:flat.offsets[k + 1]]) for k in range(len(keyframes))]
    database = KeyframeDatabase(vocabulary.num_words)
    for index, bow in enumerate(bows):
        database.add(index, bow)
    pairs = candidate_pairs(keyframes, bows, database, config.pairs)
    matches = match_pairs(keyframes, pairs, flat.offsets, config=config.pairs, progress=progress)
    laps.lap("matching")
    timestamps = np.array([k.timestamp for k in keyframes])
    anchor_stamps = None if anchor_rows is None else frames.timestamps[anchor_rows[:, 0].astype(int)]
    if metric:
        trajectory = read_tum(device_poses) if trajectory is None else trajectory
        raw = _poses_at(trajectory, timestamps, tolerance=config.pose_tolerance_s, source=device_poses)
        registered, sfm_models, sfm_reprojection = np.arange(len(keyframes)), None, None
        anchor_source = None if anchor_rows is None else \
            _poses_at(trajectory, anchor_stamps, tolerance=config.pose_tolerance_s, source=device_poses)[:, :3, 3]
    else:
        if colmap:  # another tool's structure from motion: placed like ours
            found, raw = model_poses(device_poses, frames, np.array([k.frame_index for k in keyframes]),
                                     tolerance_s=config.pose_tolerance_s)
            registered, raw, sfm_models, sfm_reprojection = np.flatnonzero(found), raw[found], None, None
            if len(registered) < 3:
                raise MapBuildError(f"{device_poses}: the model holds poses of only {len(registered)} of the "
                                    f"{len(keyframes)} keyframes (matched by file name or timestamp)")
        else:
            recovered = reconstruct_without_poses(flat, matches, cam, config=config.sfm)
            registered, raw, sfm_models = recovered.registered, recovered.poses, recovered.models
            sfm_reprojection = recovered.reprojection_px
        anchor_source = None
        if anchor_rows is not None:
            usable = _registered_anchors(anchor_stamps, timestamps[registered], config)
            anchor_rows, anchor_stamps = anchor_rows[usable], anchor_stamps[usable]
            anchor_source = np.stack([np.interp(anchor_stamps, timestamps[registered], raw[:, axis, 3])
                                      for axis in range(3)], axis=1)
    if placement is not None:  # a given placement: the anchors (if any) only check it
        raw, anchor_rows, anchor_source = placement.apply_poses(raw), None, None
    poses, anchor_positions, warped = _placed_poses(raw, timestamps[registered], anchor_rows, anchor_stamps,
                                                    anchor_source, metric=metric,
                                                    height_window_s=config.alignment.height_window_s,
                                                    gravity_aligned=gravity_aligned)
    cloud, poses, reprojection, fused = _points_from_poses(flat, matches, registered, poses, cam, config,
                                                           refine_poses=not metric and placement is None,
                                                           progress=progress)
    laps.lap("reconstruction")
    if len(cloud.xyz) < 50:
        raise MapBuildError(f"only {len(cloud.xyz)} map points could be triangulated")
    transform = _align(poses, cloud.xyz, plan, config.alignment, anchor_rows=anchor_rows,
                       anchor_positions=anchor_positions, warped=warped,
                       gravity_aligned=gravity_aligned or placement is not None, floor_height_m=floor_height_m,
                       given=placement is not None)
    warnings = _height_warnings(transform.apply_poses(poses), transform) + _anchor_line_warnings(anchor_rows)
    bundle = _assemble(keyframes, registered, flat, words, vocabulary, cloud, transform.apply_points(cloud.xyz),
                       transform.apply_poses(poses), cam, plan, config)
    laps.lap("alignment_and_points")
    seconds = time.perf_counter() - started
    bundle.alignment = transform.summary()
    bundle.build = {"footage": str(footage), "frames": len(frames), "device_poses": metric,
                    "colmap_poses": colmap,
                    "anchors": 0 if anchor_rows is None else len(anchor_rows),
                    "conf": conf, "config": to_dict(config)}
    bundle.stats = {"mean_reprojection_px": reprojection, "alignment_residual_m": transform.residual_m,
                    "build_seconds": seconds, "stage_seconds": laps.seconds, "keyframes_selected": len(keyframes),
                    "keyframe_pairs": len(pairs), "matches": len(matches), "sfm_models": sfm_models,
                    "sfm_reprojection_px": sfm_reprojection, "fusion": fused}
    check = _self_check(bundle, plan, transform.residual_m, all_anchors, frames.timestamps, config.selfcheck)
    bundle.stats["selfcheck"] = check.summary()
    if not check.passed:
        shown = _failure_outputs(bundle, plan, Path(out), check, plot=plot)
        raise MapCheckError(f"the map failed its self-check, no bundle written: {'; '.join(check.failures)}; "
                            f"see {' and '.join(str(p) for p in shown)}")
    written = save_bundle(bundle, out)
    report = BuildReport(out=written, keyframes=bundle.num_keyframes, map_points=bundle.num_points,
                         mean_reprojection_px=reprojection, alignment_residual_m=transform.residual_m,
                         build_seconds=seconds, frames=len(frames), selfcheck=bundle.stats["selfcheck"],
                         floor_shift_m=transform.floor_shift_m, warnings=warnings)
    if plot:
        from evac.mapping.plot import plot_overview
        report.plot = plot_overview(bundle, plan, written / "overview.png")
    return report


def _self_check(bundle: MapBundle, plan: floorplan.Floorplan, wall_residual_m: float, anchor_rows: np.ndarray | None,
                frame_stamps: np.ndarray, config: SelfCheckConfig) -> SelfCheck:
    """The finished map's self-check, against every anchor given (also those the build left out)."""
    anchor_xy = None if anchor_rows is None else anchor_rows[:, 1:3]
    anchor_stamps = None if anchor_rows is None else frame_stamps[anchor_rows[:, 0].astype(int)]
    return check_map(bundle.keyframe_poses[:, :3, 3], bundle.keyframe_timestamps, plan,
                     wall_residual_m=wall_residual_m, anchor_xy=anchor_xy, anchor_timestamps=anchor_stamps,
                     config=config)


def _failure_outputs(bundle: MapBundle, plan: floorplan.Floorplan, out: Path, check: SelfCheck, *,
                     plot: bool) -> list[Path]:
    """What is left of a map that failed, beside the bundle folder: its keyframe poses
    (``OUT-failed-keyframes.txt``, TUM) and, with ``plot``, its overview with the failures marked
    (``OUT-failed.png``)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    written = [write_tum(out.with_name(f"{out.name}-failed-keyframes.txt"),
                         Trajectory(timestamps=bundle.keyframe_timestamps, poses=bundle.keyframe_poses))]
    if plot:
        from evac.mapping.plot import plot_overview

        written.append(plot_overview(bundle, plan, out.with_name(f"{out.name}-failed.png"), check=check))
    return written


def build_config_of(manifest: dict) -> tuple[BuildConfig | None, str | None]:
    """The :class:`BuildConfig` a bundle was built with (None for bundles that did not record it), and why
    it could not be read back when it could not (a bundle from another version of ``evac``)."""
    recorded = manifest.get("build", {}).get("config")
    if recorded is None:
        return None, "not recorded in the manifest"
    try:
        return from_dict(BuildConfig, recorded, source="manifest build config"), None
    except ConfigError as err:
        return None, str(err)


class _Laps:
    """Wall-clock seconds per pipeline stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = round(now - self._last, 3)
        self._last = now


def _poses_at(trajectory: Trajectory, timestamps: np.ndarray, *, tolerance: float, source: str | Path
              ) -> np.ndarray:
    found, poses = trajectory.at(timestamps, tolerance=tolerance)
    if not found.all():
        missing = timestamps[~found]
        raise MapBuildError(f"{source}: no pose within {tolerance} s of {len(missing)} keyframe timestamps "
                            f"(first {missing[0]:.3f} s)")
    return poses


def _registered_anchors(anchor_stamps: np.ndarray, registered_stamps: np.ndarray, config: BuildConfig
                        ) -> np.ndarray:
    """Which anchors lie near a registered keyframe (in time): (n,) bool.

    SfM may register only part of the walk; an anchor outside it would pair with a wrong position.
    """
    gap = np.abs(anchor_stamps[:, None] - registered_stamps[None, :]).min(axis=1)
    usable = gap <= config.anchor_gap_s
    if usable.sum() < 2:
        far = ", ".join(f"{g:.2f} s" for g in gap[~usable][:5])
        raise MapBuildError(f"only {int(usable.sum())} of {len(gap)} anchors lie within {config.anchor_gap_s} s of a "
                            f"keyframe that structure from motion registered (the others: {far}); need 2")
    return usable


def _placed_poses(raw: np.ndarray, timestamps: np.ndarray, anchor_rows: np.ndarray | None,
                  anchor_stamps: np.ndarray | None, anchor_source: np.ndarray | None, *, metric: bool,
                  height_window_s: float = align.HEIGHT_WINDOW_S,
                  gravity_aligned: bool = False) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """Keyframe poses levelled, and bent onto the anchors when there are >= 3.

    Arguments:
        raw: (K, 4, 4) device or SfM poses.
        timestamps: (K,) their times.
        anchor_rows, anchor_stamps: anchors ``frame, x, y`` and their times (or None).
        anchor_source: (n, 3) positions of the raw trajectory at the anchors.
        metric: the raw poses are in metres (device); SfM poses with 2 anchors are first scaled
            and placed by the anchors' similarity, so triangulation thresholds in metres hold. Poses
            bent onto >= 3 anchors (device or SfM) and SfM poses get their slow height drift removed
            (:func:`align.level_camera_heights`, ``height_window_s``): 2D anchors cannot see it, and a
            device tracker's height drifts too (on the whole-school walk's 5,166 keyframes from drifting
            device poses the keyframes were 5.0 cm from the truth, median, of which 0.9 cm in plan; levelled,
            1.2 cm).
        gravity_aligned: the raw poses are z-up already: not levelled by the cameras' up, heights kept.
    With >= 3 anchors ``frame,x,y,z`` one 3D similarity (:func:`align.from_anchors_3d`) places the poses,
    up direction and height included.

    Returns:
        (poses (K, 4, 4), anchor positions in the poses' frame or None, whether the poses were warped
        onto the floorplan).
    """
    if anchor_rows is None:
        return raw, None, False  # the device frame is taken as the floorplan frame
    if _anchors_3d(anchor_rows):
        placed = align.from_anchors_3d(anchor_rows, anchor_source, with_scale=not metric)
        return placed.apply_poses(raw), None, True
    up = align.identity("gravity") if gravity_aligned else align.camera_up(raw)
    poses, positions = up.apply_poses(raw), up.apply_points(anchor_source)
    align.check_anchor_spread(positions, poses[:, :3, 3])
    if len(anchor_rows) >= 3:
        agree = np.ones(len(anchor_rows), dtype=bool) if metric else \
            align.consistent_anchors(anchor_stamps, positions, anchor_rows[:, 1:3])
        poses = align.warp_by_anchors(poses, timestamps, anchor_stamps[agree], positions[agree],
                                      anchor_rows[agree, 1:3])
        positions, warped = None, True
    elif metric:
        return poses, positions, False
    else:
        placed = align.from_anchors(anchor_rows, positions)
        poses, positions, warped = placed.apply_poses(poses), placed.apply_points(positions), False
    if not gravity_aligned:
        poses = align.level_camera_heights(poses, timestamps, window_s=height_window_s)
    return poses, positions, warped


def _points_from_poses(flat: FlatFeatures, matches: np.ndarray, registered: np.ndarray, poses: np.ndarray,
                       camera: Camera, config: BuildConfig, *, refine_poses: bool = False, progress: bool = True
                       ) -> tuple[PointCloud, np.ndarray, float, dict | None]:
    """Triangulate the tracks among the registered keyframes with their poses, then bundle-adjust.

    With ``refine_poses`` (SfM poses placed by the anchors) the poses are then freed in a
    bundle adjustment with position priors (:mod:`mapping.priors`) and the points triangulated
    afresh with the refined poses.

    Returns:
        (point cloud, poses (R, 4, 4) of the registered keyframes, mean reprojection error px, what fusion
        did (None when off)).
    """
    count = len(flat.offsets) - 1
    tracks = build_tracks(matches[np.isin(flat.keyframe[matches], registered).all(axis=1)], flat.keyframe)
    full = np.repeat(np.eye(4)[None], count, axis=0)
    full[registered] = poses
    cloud, reprojection, fused = _triangulate_and_adjust(tracks, flat, full, registered, camera, config,
                                                         progress=progress)
    if refine_poses:
        full[registered] = adjust_with_position_priors(cloud, flat.xy, flat.keyframe, flat.offsets, full, registered,
                                                       camera, config=config.priors,
                                                       triangulation=config.triangulation)
        cloud, reprojection, fused = _triangulate_and_adjust(tracks, flat, full, registered, camera, config,
                                                             progress=progress)
    return cloud, full[registered], reprojection, fused


def _triangulate_and_adjust(tracks: Tracks, flat: FlatFeatures, poses: np.ndarray, registered: np.ndarray,
                            camera: Camera, config: BuildConfig, *, progress: bool = True
                            ) -> tuple[PointCloud, float, dict | None]:
    """Points of the tracks with the poses (K, 4, 4) held fixed, fused (:mod:`mapping.fusion`) and
    triangulated again, then bundle-adjusted; the mean reprojection error px and what fusion did."""
    cloud = triangulate_tracks(tracks, flat.xy, flat.keyframe, poses, camera, config.triangulation)
    fused = None
    if config.fusion.enabled:
        longer, stats = fuse(cloud, flat.xy, flat.octave, flat.descriptors, flat.offsets, poses, registered, camera,
                             config.orb, config.fusion, progress=progress)
        cloud, fused = triangulate_tracks(longer, flat.xy, flat.keyframe, poses, camera, config.triangulation), \
            stats.summary()
    cloud, _, reprojection = bundle_adjust(cloud, flat.xy, flat.keyframe, flat.offsets, poses, camera,
                                           config.triangulation)
    return cloud, reprojection, fused


def _align(poses: np.ndarray, points: np.ndarray, plan: floorplan.Floorplan, config: align.MapAlignmentConfig, *,
           anchor_rows: np.ndarray | None, anchor_positions: np.ndarray | None, warped: bool,
           gravity_aligned: bool = False, floor_height_m: float | None = None, given: bool = False
           ) -> align.Alignment:
    """Place (anchors; identity for warped, floorplan-frame or ``given``-transform poses), floor at z = 0 (detected,
    given, or the gravity-aligned poses' own), then wall ICP (only checked for warped or given poses)."""
    if given:
        coarse = align.identity("given-transform")
    elif warped:
        coarse = align.identity("anchors-3d" if _anchors_3d(anchor_rows) else "anchor-warp")
        coarse.anchors = len(anchor_rows)
    elif anchor_rows is None:
        coarse = align.identity("device-frame")
    else:
        up = align.identity("gravity") if gravity_aligned else align.camera_up(poses)
        placed = align.from_anchors(anchor_rows, up.apply_points(anchor_positions))
        coarse = _keep_anchor_stats(up.then(placed, method="camera-up+anchors"), placed)
    if floor_height_m is not None:
        floor = align.Alignment(scale=1.0, rotation=np.eye(3), translation=np.array([0.0, 0.0, -floor_height_m]),
                                method="floor-given")
    elif gravity_aligned:
        floor = align.identity("device-height")
    elif anchor_rows is not None and _anchors_3d(anchor_rows):
        floor = align.identity("anchor-heights")
    else:
        floor = align.floor(coarse.apply_poses(poses), coarse.apply_points(points), config, plan=plan,
                            floorplan_frame=anchor_rows is None)
    coarse = _keep_anchor_stats(coarse.then(floor, method=f"{coarse.method}+{floor.method}"), coarse)
    coarse.floor_shift_m = float(floor.translation[2])
    placed = coarse.apply_points(points)
    icp = align.wall_check(placed, plan, config) if warped or given else align.refine_with_walls(placed, plan, config)
    final = _keep_anchor_stats(coarse.then(icp, method=f"{coarse.method}+{icp.method}"), coarse)
    final.residual_m, final.wall_points = icp.residual_m, icp.wall_points
    final.floor_shift_m = coarse.floor_shift_m
    return final


def _anchors_3d(anchor_rows: np.ndarray) -> bool:
    """Anchors with heights (``frame,x,y,z``), enough of them (3) for a 3D similarity."""
    return anchor_rows.shape[1] == 4 and len(anchor_rows) >= 3


LOW_CAMERA_M = 1.2
"""A map whose cameras end up lower than this above its floor (median, m) probably took a table top or a
low shelf for the floor (a person holds a device at 1.2-1.7 m): the build warns."""


def _height_warnings(poses: np.ndarray, transform: align.Alignment) -> tuple[str, ...]:
    """A warning when the floor found leaves the cameras implausibly low."""
    height = float(np.median(poses[:, 2, 3]))
    if height >= LOW_CAMERA_M or "floor-plane" not in transform.method:
        return ()
    return (f"the floor found leaves the cameras {height:.2f} m above it (median; a hand-held device is "
            f"1.2-1.7 m high): it may be a table top. The map was shifted {transform.floor_shift_m:+.2f} m; give "
            "--floor-height, or --gravity-aligned for metric z-up device poses",)


def _anchor_line_warnings(anchor_rows: np.ndarray | None) -> tuple[str, ...]:
    """A warning when anchors with heights lie so near one line that the map's roll about it is weakly fixed."""
    if anchor_rows is None or not _anchors_3d(anchor_rows):
        return ()
    offset = align.line_offset(anchor_rows[:, 1:4])
    if offset >= align.ANCHOR_LINE_OFFSET_M:
        return ()
    return (f"the anchors lie {offset:.2f} m (RMS) from one line: they fix the map's roll about it poorly (an "
            f"error of 1 cm in them tilts the map by {np.degrees(0.01 / max(offset, 1e-6)):.1f} deg); add an anchor "
            f"away from that line",)


def _keep_anchor_stats(alignment: align.Alignment, source: align.Alignment) -> align.Alignment:
    alignment.anchors, alignment.anchor_rmse_m = source.anchors, source.anchor_rmse_m
    return alignment


def _assemble(keyframes: list[Keyframe], registered: np.ndarray, flat: FlatFeatures, words: np.ndarray,
              vocabulary: Vocabulary, cloud: PointCloud, xyz: np.ndarray, poses: np.ndarray, camera: Camera,
              plan: floorplan.Floorplan, config: BuildConfig) -> MapBundle:
    """The bundle of the registered keyframes (features renumbered, points' statistics computed)."""
    keep = np.isin(flat.keyframe, registered)
    new_id = np.full(len(flat.xy), -1, dtype=np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    sizes = np.diff(flat.offsets)[registered]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    keyframe_index = np.full(len(keyframes), -1, dtype=np.int64)
    keyframe_index[registered] = np.arange(len(registered))
    obs_feature = new_id[cloud.obs_feature]
    feature_point = np.full(int(keep.sum()), -1, dtype=np.int64)
    feature_point[obs_feature] = cloud.obs_point
    obs_keyframe = keyframe_index[flat.keyframe[cloud.obs_feature]]
    descriptors = flat.descriptors[keep]
    normals, ranges = viewing_geometry(xyz, cloud.obs_point, obs_keyframe, flat.octave[cloud.obs_feature],
                                       poses[:, :3, 3], scale_factor=config.orb.scale_factor,
                                       nlevels=config.orb.nlevels)
    return MapBundle(
        camera=camera, orb=config.orb, keyframe_poses=poses,
        keyframe_timestamps=np.array([keyframes[k].timestamp for k in registered]), keyframe_offsets=offsets,
        feature_xy=flat.xy[keep], feature_octave=flat.octave[keep], feature_angle=flat.angle[keep],
        feature_descriptors=descriptors, feature_point=feature_point, feature_word=words[keep],
        points_xyz=xyz, point_descriptors=representative_descriptors(len(xyz), cloud.obs_point, obs_feature,
                                                                     descriptors),
        point_normals=normals, point_distance_range=ranges,
        covisibility=covisibility_edges(cloud.obs_point, obs_keyframe), vocabulary=vocabulary,
        floorplan_checksum=plan.checksum())
