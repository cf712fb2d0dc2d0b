"""Rendering a walk to a footage folder, and the footage cache.

A footage folder holds::

    frames/000000.jpg ...   the images (BGR JPEG)
    video.mp4               the same frames as mp4v video (only with ``video=True``)
    depth/000000.png ...    z-depth in millimetres, uint16, 0 = nothing hit (only with ``depth=True``)
    groundtruth.txt         TUM, camera-to-world in the floorplan frame, OpenCV camera axes
    device_poses.txt        TUM, the same walk in the device's start frame, with tracker drift
    camera.yaml             OpenCV FileStorage intrinsics
    meta.json               the parameters, frame count and measured render time
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from evac.core.cache import cache_dir
from evac.core.camera import Camera, write_camera
from evac.core.errors import FootageError
from evac.core.progress import progress_bar
from evac.core.trajectory import Trajectory, write_tum
from evac.floorplan.io import load
from evac.floorplan.model import Floorplan
from evac.synth.building import build_building
from evac.synth.device import device_trajectory
from evac.synth.effects import VIDEO_EXPOSURE_MS, Effects, blur_poses, exposure_gain, sensor_noise
from evac.synth.renderer import Renderer, to_bgr8
from evac.synth.walk import WalkKind, make_walk

SYNTH_VERSION = 11
"""Bump when rendering or walks change, so cached footage is rendered again."""
BLUR_VERSION = 3
"""Bump when motion blur changes (keys only blurred footage, so other cached footage stays valid)."""
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre."""


@dataclass(frozen=True)
class FootageSpec:
    """Everything that decides the footage (also the cache key).

    Attributes:
        walk: "mapping" or "query".
        seconds: clip length cap (None: the whole walk).
        fps: frame rate.
        seed: the walk's seed (route, pace, head motion, device drift, sensor noise).
        scene_seed: the building's appearance (paint, tiles, posters); keep it fixed so that
            every walk, mapping or query, sees the same building.
        width, height, hfov: pinhole camera (hfov in degrees).
        distortion: OpenCV (k1, k2, p1, p2); the images are rendered through it exactly.
        noise, blur, exposure_drift: camera effects.
        exposure_ms: exposure of a blurred frame (the camera's, not 1/fps: see ``VIDEO_EXPOSURE_MS``).
        jpeg_quality: JPEG quality of the frames.
        depth: also write depth PNGs.
        video: also write video.mp4.
    """

    walk: str = WalkKind.MAPPING.value
    seconds: float | None = None
    fps: float = 10.0
    seed: int = 0
    scene_seed: int = 0
    width: int = 640
    height: int = 480
    hfov: float = 65.0
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    noise: bool = False
    blur: bool = False
    exposure_drift: bool = False
    exposure_ms: float = VIDEO_EXPOSURE_MS
    jpeg_quality: int = 95
    depth: bool = False
    video: bool = False

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "distortion", tuple(float(d) for d in self.distortion))
        except (TypeError, ValueError):
            raise FootageError(f"distortion must be four numbers k1,k2,p1,p2, got {self.distortion!r}") from None
        if self.walk not in {k.value for k in WalkKind}:
            raise FootageError(f"unknown walk {self.walk!r}; use one of {[k.value for k in WalkKind]}")
        for name in ("seed", "scene_seed"):
            if not 0 <= getattr(self, name) < 2**32:
                raise FootageError(f"{name.replace('_', ' ')} must be an integer in 0..2^32-1, got {getattr(self, name)}")
        if self.seconds is not None and not (np.isfinite(self.seconds) and self.seconds > 0):
            raise FootageError(f"seconds must be positive, got {self.seconds}")
        if not (np.isfinite(self.fps) and 0 < self.fps <= 240):
            raise FootageError(f"fps must lie in (0, 240], got {self.fps}")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise FootageError(f"image size must be 16..8192 pixels, got {self.width}x{self.height}")
        if not (np.isfinite(self.hfov) and 10 <= self.hfov <= 150):
            raise FootageError(f"hfov must lie in [10, 150] degrees, got {self.hfov}")
        if len(self.distortion) != 4 or not np.isfinite(self.distortion).all():
            raise FootageError(f"distortion must be four finite numbers k1,k2,p1,p2, got {self.distortion}")
        if not (np.isfinite(self.exposure_ms) and 0 < self.exposure_ms <= 1000):
            raise FootageError(f"exposure must lie in (0, 1000] ms, got {self.exposure_ms}")
        if not 1 <= self.jpeg_quality <= 100:
            raise FootageError(f"jpeg quality must lie in 1..100, got {self.jpeg_quality}")

    def camera(self) -> Camera:
        """The camera these parameters describe."""
        base = Camera.from_hfov(self.width, self.height, self.hfov)
        return Camera(width=base.width, height=base.height, fx=base.fx, fy=base.fy, cx=base.cx, cy=base.cy,
                      dist=np.array(self.distortion, dtype=float))

    def effects(self) -> Effects:
        """The camera effects these parameters switch on."""
        return Effects(noise=self.noise, blur=self.blur, exposure_drift=self.exposure_drift,
                       exposure_ms=self.exposure_ms)


def footage_key(plan: Floorplan, spec: FootageSpec) -> str:
    """Cache key: every parameter, the floor (grid, exits, doors) and the synth version."""
    digest = hashlib.sha256()
    fields = asdict(spec)
    if spec.blur:
        versions = {"version": SYNTH_VERSION, "blur_version": BLUR_VERSION}
    else:  # the exposure only shapes blur: unblurred footage keeps its key
        versions = {"version": SYNTH_VERSION}
        del fields["exposure_ms"]
    digest.update(json.dumps({"spec": fields, **versions}, sort_keys=True).encode())
    digest.update(plan.checksum().encode())
    for door in plan.doors:
        digest.update(door.name.encode())
        digest.update(np.ascontiguousarray(door.polygon, dtype=float).tobytes())
    return digest.hexdigest()[:16]


def make_spec(**options) -> FootageSpec:
    """A FootageSpec from keyword options, with a user-facing error for unknown names."""
    try:
        return FootageSpec(**options)
    except TypeError as err:
        raise FootageError(f"bad footage option: {err}") from None


def render_walk(floorplan_yaml: str | Path, out_dir: str | Path, *, progress: bool = True, **options) -> Path:
    """Render a walk through a floorplan into ``out_dir`` (see the module docstring for its files).

    Arguments:
        floorplan_yaml: the floorplan.
        out_dir: output folder (created; existing files of the same names are overwritten).
        progress: show a progress bar on stderr.
        options: any :class:`FootageSpec` field: walk="mapping"|"query", seconds=None (whole walk),
            fps=10, seed=0, width=640, height=480, hfov=65, distortion=(k1, k2, p1, p2), noise,
            blur, exposure_drift (False), jpeg_quality=95, depth=False, video=False.

    Returns:
        ``out_dir`` as a Path.
    """
    spec = make_spec(**options)
    return render_spec(load(floorplan_yaml), spec, Path(out_dir), progress=progress)


def cached_walk(floorplan_yaml: str | Path, *, progress: bool = True, **options) -> Path:
    """The footage folder for these options, rendered into the cache unless already there.

    The folder is ``cache_dir("footage", "<floor>-<walk>-<key>")``, keyed by every option, the
    floor and SYNTH_VERSION; it is rendered under a temporary name and renamed when complete,
    so a half-rendered folder is never returned. Options are those of :func:`render_walk`.
    """
    plan = load(floorplan_yaml)
    spec = make_spec(**options)
    root = cache_dir("footage")
    final = root / f"{plan.name}-{spec.walk}-{footage_key(plan, spec)}"
    if (final / "meta.json").is_file():
        return final
    partial = root / f".partial-{final.name}-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    render_spec(plan, spec, partial, progress=progress)
    try:
        partial.rename(final)
    except OSError:  # another process finished the same footage first
        shutil.rmtree(partial, ignore_errors=True)
        if not (final / "meta.json").is_file():
            raise
    return final


def render_spec(plan: Floorplan, spec: FootageSpec, out_dir: Path, *, progress: bool = True) -> Path:
    """Render footage for a loaded floorplan and a spec into ``out_dir``."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "frames").mkdir(exist_ok=True)
    except OSError as err:
        raise FootageError(f"cannot create the output folder {out_dir}: {err.strerror}") from None
    building = build_building(plan, seed=spec.scene_seed)
    camera = spec.camera()
    truth = make_walk(building, WalkKind(spec.walk), fps=spec.fps, seed=spec.seed, seconds=spec.seconds)
    write_tum(out_dir / "groundtruth.txt", truth)
    write_tum(out_dir / "device_poses.txt", device_trajectory(truth, seed=spec.seed))
    write_camera(out_dir / "camera.yaml", camera)
    renderer = Renderer(building, camera, seed=spec.scene_seed)
    timings = _render_frames(renderer, truth, spec, out_dir, progress=progress)
    meta = {
        "floorplan": str(plan.source) if plan.source else plan.name,
        "floorplan_checksum": plan.checksum(),
        "synth_version": SYNTH_VERSION,
        "spec": asdict(spec),
        "frames": len(truth),
        "duration_s": float(truth.timestamps[-1]) if len(truth) else 0.0,
        "ms_per_frame_median": float(np.median(timings) * 1000) if timings else None,
        "depth_scale": DEPTH_SCALE if spec.depth else None,
    }
    (out_dir / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return out_dir


def _render_frames(renderer: Renderer, truth: Trajectory, spec: FootageSpec, out_dir: Path, *,
                   progress: bool) -> list[float]:
    """Render, post-process and write every frame; returns the render seconds per frame."""
    frames_dir = out_dir / "frames"
    frames_dir.mkdir(exist_ok=True)
    if spec.depth:
        (out_dir / "depth").mkdir(exist_ok=True)
    writer = None
    if spec.video:
        writer = cv2.VideoWriter(str(out_dir / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), spec.fps,
                                 (spec.width, spec.height))
    effects = spec.effects()
    timings = []
    try:
        for index in progress_bar(range(len(truth)), show=progress, desc="render", unit="frame"):
            started = time.perf_counter()
            image, depth = _frame(renderer, truth, index, spec, effects)
            timings.append(time.perf_counter() - started)
            name = f"{index:06d}"
            cv2.imwrite(str(frames_dir / f"{name}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
            if spec.depth:
                cv2.imwrite(str(out_dir / "depth" / f"{name}.png"), depth_png(depth))
            if writer is not None:
                writer.write(image)
    finally:
        if writer is not None:
            writer.release()
    _write_frame_list(frames_dir, truth.timestamps)
    return timings


def _write_frame_list(frames_dir: Path, timestamps: np.ndarray) -> None:
    """``frames/rgb.txt`` (TUM RGB-D style ``timestamp filename``): the exact time of every frame."""
    lines = ["# timestamp filename"] + [f"{t:.6f} {i:06d}.jpg" for i, t in enumerate(timestamps)]
    (frames_dir / "rgb.txt").write_text("\n".join(lines) + "\n")


def _frame(renderer: Renderer, truth: Trajectory, index: int, spec: FootageSpec,
           effects: Effects) -> tuple[np.ndarray, np.ndarray]:
    """One post-processed BGR image and its (unblurred) depth."""
    frame = renderer.render(truth.poses[index])
    if not (effects.blur or effects.noise or effects.exposure_drift):
        return frame.image, frame.depth
    linear = frame.linear
    if effects.blur:
        poses = blur_poses(truth, index, focal=renderer.camera.fx, effects=effects)
        extra = [renderer.render(pose).linear for pose in poses]
        linear = np.mean(extra, axis=0)
    if effects.exposure_drift:
        linear = linear * exposure_gain(float(truth.timestamps[index]), seed=spec.seed)
    if effects.noise:
        linear = sensor_noise(linear, seed=spec.seed, frame=index)
    return to_bgr8(linear), frame.depth


def depth_png(depth: np.ndarray) -> np.ndarray:
    """Depth in metres as uint16 PNG units of 1/DEPTH_SCALE m; 0 where nothing was hit or out of range."""
    scaled = np.where(np.isfinite(depth), np.round(depth * DEPTH_SCALE), 0)
    return np.where(scaled < 65535, scaled, 0).astype(np.uint16)


def read_depth(path: str | Path) -> np.ndarray:
    """A depth PNG back in metres (float32); nan where nothing was hit."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise FootageError(f"cannot read depth image {path}")
    return np.where(raw > 0, raw / DEPTH_SCALE, np.nan).astype(np.float32)
