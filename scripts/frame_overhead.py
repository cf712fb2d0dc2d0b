"""Per-request overhead of the localization backends over a single frame: the master's round trip of one
frame minus the worker's own time for it, for local worker processes and for Ray replicas.

    python scripts/frame_overhead.py --map MAP_DIR --footage FOOTAGE_DIR [--frames 60]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time

import numpy as np

from evac.harness.footage import load_recording
from evac.server.backends import map_localizer
from evac.server.localization import FrameJob, Intrinsics, LocalizationPool, ProcessLauncher
from evac.server.ray_backend import RayLauncher


async def overheads(launcher, map_dir: str, job: FrameJob, frames: int) -> dict:
    """Median and p95 of round trip, worker time and their difference (ms) over ``frames`` sequential calls."""
    pool = LocalizationPool(factory=map_localizer, args=(map_dir, None), workers=1, launcher=launcher)
    await pool.start()
    try:
        rows = []
        for k in range(frames + 5):
            start = time.perf_counter()
            outcome = await pool.localize(job, worker=0)
            total = time.perf_counter() - start
            if k >= 5:  # warm-up
                rows.append((total * 1000, outcome.worker_seconds * 1000))
    finally:
        pool.stop()
    rows = np.array(rows)
    summary = lambda v: {"p50": round(float(np.median(v)), 2), "p95": round(float(np.percentile(v, 95)), 2)}
    return {"round_trip_ms": summary(rows[:, 0]), "worker_ms": summary(rows[:, 1]),
            "overhead_ms": summary(rows[:, 0] - rows[:, 1])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", required=True, help="map bundle folder")
    parser.add_argument("--footage", required=True, help="footage folder; its first frame is sent")
    parser.add_argument("--frames", type=int, default=60, help="frames timed per backend")
    args = parser.parse_args()
    recording = load_recording(args.footage, with_frames=True)
    camera = recording.camera
    job = FrameJob(client_id="bench", image=recording.image_bytes(0), timestamp=0.0,
                   intrinsics=Intrinsics(fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy))
    report = {"process": asyncio.run(overheads(ProcessLauncher(), args.map, job, args.frames)),
              "ray": asyncio.run(overheads(RayLauncher(), args.map, job, args.frames))}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
