"""The sample map of a bundled floor: synthetic mapping walk -> ``mapping`` build, kept in the cache."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from evac.core.cache import cache_dir
from evac.core.trajectory import read_tum

if TYPE_CHECKING:
    from evac.mapping.build import BuildConfig

ANCHOR_EVERY_S = 5.0
"""The recording person marks where they stand on the floorplan about this often."""


def sample_map(floorplan_yaml: str | Path, *, seconds: float | None = None, fps: float = 5.0, seed: int = 0,
               progress: bool = True) -> Path:
    """The map bundle of a floor's synthetic mapping walk, built once and then reused from the cache.

    Arguments:
        floorplan_yaml: the floorplan.
        seconds: length of the mapping walk (None: the whole tour).
        fps: its frame rate.
        seed: walk and texture seed.
        progress: progress bars on stderr.

    Returns:
        The bundle directory.
    """
    from evac.mapping.alignment import write_anchors
    from evac.mapping.build import BuildConfig
    from evac.mapping.build import main as build_map
    from evac.synth.footage import cached_walk

    footage = cached_walk(floorplan_yaml, walk="mapping", seconds=seconds, fps=fps, seed=seed, progress=progress)
    out = cache_dir("maps") / footage.name
    if _built_as(out, BuildConfig()):
        return out
    truth = read_tum(footage / "groundtruth.txt")
    every = max(int(round(ANCHOR_EVERY_S / max(float(truth.timestamps[1] - truth.timestamps[0]), 1e-6))), 1)
    anchors = write_anchors(truth, cache_dir("maps", "anchors") / f"{footage.name}.csv", every=every)
    build_map(footage / "frames", footage / "camera.yaml", floorplan_yaml, out,
              device_poses=footage / "device_poses.txt", anchors=anchors, progress=progress)
    return out


def _built_as(bundle: Path, config: BuildConfig) -> bool:
    """Whether a cached bundle passed its self-check and was built with ``config`` (a bundle of an older
    evac, without a self-check or with other build settings, is rebuilt)."""
    from evac.core.confs import to_dict
    from evac.mapping.bundle import read_manifest

    if not (bundle / "manifest.json").is_file():
        return False
    manifest = read_manifest(bundle)
    return bool(manifest.get("stats", {}).get("selfcheck", {}).get("passed")) and \
        manifest.get("build", {}).get("config") == json.loads(json.dumps(to_dict(config)))
