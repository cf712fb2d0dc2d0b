"""``evac localize``: localize footage against a map bundle, optionally scored against ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import faiss

from evac.core.camera import read_camera
from evac.core.trajectory import read_tum, write_tum
from evac.localize.errors import LocalizeError
from evac.localize.evaluate import evaluate
from evac.localize.localizer import Localizer
from evac.localize.run import LocalizeMode, localize_footage
from evac.mapping.frames import open_footage


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac localize``."""
    parser = subparsers.add_parser(
        "localize", help="localize footage against a map bundle (TUM trajectory, accuracy report)",
        description="Localize every frame of a video or image folder against a map bundle. Writes the "
                    "localized frames as a TUM trajectory (failed frames are absent) and, with --gt, an "
                    "accuracy report as JSON.")
    parser.add_argument("map_dir", metavar="MAPDIR", type=Path, help="map bundle folder (evac map build)")
    parser.add_argument("--footage", required=True, type=Path, help="video file or folder of frames")
    parser.add_argument("--camera", required=True, type=Path, help="intrinsics, OpenCV FileStorage YAML")
    parser.add_argument("--mode", choices=[m.value for m in LocalizeMode], default=LocalizeMode.RELOCALIZE.value,
                        help="relocalize: every frame on its own; track: the footage is one device's stream")
    parser.add_argument("--gt", type=Path, help="ground-truth TUM trajectory of the footage")
    parser.add_argument("--out", required=True, type=Path, help="output TUM trajectory")
    parser.add_argument("--report", type=Path, help="output JSON report (needs --gt)")
    parser.add_argument("--fps", type=float, default=30.0,
                        help="frame rate of an image folder that carries no timestamps (default 30)")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV / faiss threads (default 1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Localize, write the trajectory, and report."""
    if args.report is not None and args.gt is None:
        raise LocalizeError("--report needs --gt (the report compares with ground truth)")
    cv2.setNumThreads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    camera = read_camera(args.camera)
    footage = open_footage(args.footage, fps=args.fps)
    truth = read_tum(args.gt) if args.gt is not None else None
    localizer = Localizer(args.map_dir)
    result = localize_footage(localizer, footage, camera, mode=LocalizeMode(args.mode))
    write_tum(args.out, result.trajectory)
    summary = {"frames": result.frames, "localized": len(result.trajectory)}
    if truth is not None:
        summary = evaluate(result.trajectory, truth, frames=result.frames, ms_per_frame=result.ms_per_frame).to_json()
        if args.report is not None:
            args.report.parent.mkdir(parents=True, exist_ok=True)
            args.report.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0
