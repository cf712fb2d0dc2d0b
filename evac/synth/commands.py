"""``evac synth``: render synthetic walkthrough footage of a floorplan."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from evac.core.arguments import (add_floorplan_argument, add_json_switch, add_quiet_argument, print_result, random_seed,
                                 subcommand_group)
from evac.synth.bench import bench
from evac.core.errors import FootageError
from evac.synth.effects import VIDEO_EXPOSURE_MS
from evac.synth.footage import render_walk
from evac.synth.walk import WalkKind


def parse_distortion(text: str) -> tuple[float, float, float, float]:
    """``K1,K2,P1,P2`` as four floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise FootageError(f"--distortion expects four numbers K1,K2,P1,P2, got {text!r}") from None
    if len(values) != 4:
        raise FootageError(f"--distortion expects four numbers K1,K2,P1,P2, got {text!r}")
    return values  # type: ignore[return-value]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``synth`` subcommand."""
    p = subparsers.add_parser("synth", help="render a synthetic headset walkthrough with exact ground truth",
                              description="Render a walk through the floorplan: frames/, groundtruth.txt, "
                              "device_poses.txt, camera.yaml, meta.json (and depth/, video.mp4 on request). "
                              "Prints a summary (--json: meta.json's content).")
    add_floorplan_argument(p, positional_alias=True)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--walk", choices=[k.value for k in WalkKind], default=WalkKind.MAPPING.value,
                   help="mapping: a tour of every room, corridor and exit; query: from a seeded spot to the "
                   "nearest exit")
    p.add_argument("--seconds", type=float, default=None, help="clip length cap (default: the whole walk)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second")
    p.add_argument("--seed", type=random_seed, default=0, help="walk seed (route, pace, head motion, drift, noise)")
    p.add_argument("--scene-seed", type=random_seed, default=0,
                   help="building appearance seed; keep it equal for the mapping and the query walks")
    p.add_argument("--width", type=int, default=640, help="image width (px)")
    p.add_argument("--height", type=int, default=480, help="image height (px)")
    p.add_argument("--hfov", type=float, default=65.0, help="horizontal field of view (deg)")
    p.add_argument("--distortion", default="0,0,0,0", metavar="K1,K2,P1,P2",
                   help="OpenCV distortion; write --distortion=-0.3,0.1,0,0 when K1 is negative")
    p.add_argument("--noise", action="store_true", help="sensor noise")
    p.add_argument("--blur", action="store_true", help="motion blur")
    p.add_argument("--exposure-ms", type=float, default=VIDEO_EXPOSURE_MS, metavar="MS",
                   help="exposure of a blurred frame (default: one interval of 30 fps video, whatever --fps)")
    p.add_argument("--exposure-drift", action="store_true", help="slowly drifting exposure")
    p.add_argument("--jpeg-quality", type=int, default=95, help="JPEG quality of the frames (1-100)")
    p.add_argument("--depth", action="store_true", help="also write depth/ (uint16 PNG, millimetres)")
    p.add_argument("--video", action="store_true", help="also write video.mp4 (mp4v)")
    add_json_switch(p, help="print the footage summary (meta.json) as JSON on stdout")
    add_quiet_argument(p)
    p.set_defaults(func=run)
    b = subcommand_group(subparsers, "bench", help="benchmarks").add_parser(
        "synth", help="render time, ORB keypoints and verified neighbour matches of synthetic footage",
        description="Render consecutive frames of the mapping walk (640x480, 65 deg, 10 fps) and print "
        "(as JSON with --json) ms_per_frame_median, cpu_ms_per_frame_median, orb_keypoints_median, "
        "verified_matches_neighbours_median, load_average_1min.")
    add_floorplan_argument(b, positional_alias=True)
    b.add_argument("--frames", type=int, default=60, help="frames rendered and matched (>= 2)")
    b.add_argument("--seed", type=random_seed, default=0, help="walk seed")
    add_json_switch(b, help="print the figures as JSON on stdout")
    add_quiet_argument(b)
    b.set_defaults(func=run_bench)


def run(args: argparse.Namespace) -> int:
    """Render and print the footage summary (meta.json) as JSON."""
    out = render_walk(args.floorplan, args.out, walk=args.walk, seconds=args.seconds, fps=args.fps,
                      seed=args.seed, scene_seed=args.scene_seed, width=args.width, height=args.height, hfov=args.hfov,
                      distortion=parse_distortion(args.distortion), noise=args.noise, blur=args.blur,
                      exposure_drift=args.exposure_drift, exposure_ms=args.exposure_ms,
                      jpeg_quality=args.jpeg_quality, depth=args.depth, video=args.video, progress=not args.quiet)
    meta_path = out / "meta.json"
    if not meta_path.is_file():
        raise FootageError(f"rendering finished without writing {meta_path}")
    meta = {"out": str(out), **json.loads(meta_path.read_text())}
    print_result(meta, as_json=args.json)
    return 0


def run_bench(args: argparse.Namespace) -> int:
    """Measure and print the figures as JSON."""
    if args.frames < 2:
        raise FootageError(f"--frames must be at least 2, got {args.frames}")
    print_result(asdict(bench(args.floorplan, frames=args.frames, seed=args.seed, progress=not args.quiet)),
                 as_json=args.json)
    return 0
