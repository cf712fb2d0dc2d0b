"""Pose-only recordings for a crowd: synth's evacuee-like query walks, without rendering any frame.

Each walk folder holds ``groundtruth.txt`` (camera-to-floorplan, TUM) and ``camera.yaml``, which is
all a pose-only replay needs; they are kept in the cache, keyed by floor, count, rate and seed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from evac.core.cache import cache_dir
from evac.core.camera import Camera, write_camera
from evac.core.errors import EvacError
from evac.core.trajectory import write_tum
from evac.floorplan.io import load
from evac.synth.building import build_building
from evac.synth.footage import SYNTH_VERSION
from evac.synth.walk import WalkKind, make_walk

DONE = "walks.done"
MAX_TRIES = 3
"""Seeds tried per walk wanted."""


class CrowdError(EvacError):
    """Not enough usable walks."""


def pose_walks(floorplan_yaml: str | Path, *, count: int = 8, fps: float = 10.0, seed: int = 0) -> list[Path]:
    """Folders of ``count`` query walks through a floor (made once, then read from the cache).

    Walks that leave the walkable floor anywhere (synth gives a few degenerate ones) are skipped
    and the next seed is tried.

    Arguments:
        floorplan_yaml: the floorplan.
        count: number of different walks (seeds from ``seed`` on).
        fps: pose rate of the walks.
        seed: first walk seed.

    Returns:
        The walk folders, each replayable with ``evac replay --mode poses``.
    """
    plan = load(floorplan_yaml)
    key = hashlib.sha256(f"{plan.checksum()}-{count}-{fps}-{seed}-{SYNTH_VERSION}-on-floor".encode()).hexdigest()[:12]
    root = cache_dir("pose-walks", f"{plan.name}-{key}")
    folders = [root / f"walk{i:03d}" for i in range(count)]
    if (root / DONE).is_file():
        return folders
    building = build_building(plan, seed=seed)
    camera = Camera.from_hfov(640, 480, 65.0)
    walks = (make_walk(building, WalkKind.QUERY, fps=fps, seed=s) for s in range(seed, seed + MAX_TRIES * count))
    on_floor = (w for w in walks if plan.is_free(w.positions[:, :2]).all())
    for folder, walk in zip(folders, on_floor):
        folder.mkdir(parents=True, exist_ok=True)
        write_tum(folder / "groundtruth.txt", walk)
        write_camera(folder / "camera.yaml", camera)
    if not all((folder / "groundtruth.txt").is_file() for folder in folders):
        raise CrowdError(f"synth made fewer than {count} walks on the walkable floor of {plan.name}")
    (root / DONE).write_text(f"{count}\n")
    return folders
