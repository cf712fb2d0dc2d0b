"""The sample map of a bundled floor: synthetic mapping walk -> ``mapping`` build, kept in the cache."""

from __future__ import annotations

from pathlib import Path

from evac.core.cache import cache_dir
from evac.core.trajectory import read_tum

ANCHOR_EVERY_S = 5.0
"""The recording person marks where they stand on the floorplan about this often."""


def write_anchors(footage: Path, out_csv: Path, *, every_s: float = ANCHOR_EVERY_S) -> Path:
    """Anchors CSV ``frame,x,y`` of a walk: the floorplan positions a recording person would mark."""
    truth = read_tum(footage / "groundtruth.txt")
    step = max(int(round(every_s / max(float(truth.timestamps[1] - truth.timestamps[0]), 1e-6))), 1)
    rows = [f"{i},{truth.poses[i][0, 3]:.3f},{truth.poses[i][1, 3]:.3f}" for i in range(0, len(truth), step)]
    out_csv.write_text("frame,x,y\n" + "\n".join(rows) + "\n")
    return out_csv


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
    from evac.mapping.build import main as build_map
    from evac.synth.footage import cached_walk

    footage = cached_walk(floorplan_yaml, walk="mapping", seconds=seconds, fps=fps, seed=seed, progress=progress)
    out = cache_dir("maps") / footage.name
    if (out / "manifest.json").is_file():
        return out
    anchors = write_anchors(footage, cache_dir("maps", "anchors") / f"{footage.name}.csv")
    build_map(footage / "frames", footage / "camera.yaml", floorplan_yaml, out,
              device_poses=footage / "device_poses.txt", anchors=anchors, progress=progress)
    return out
