"""``evac localize``: localize footage against a map bundle, optionally scored against ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import faiss

from evac.core.arguments import (add_conf_arguments, add_json_switch, add_map_argument, add_quiet_argument,
                                 add_report_argument, print_result, resolve_conf, write_json)
from evac.core.camera import read_camera
from evac.core.trajectory import read_kapture, read_tum, write_tum
from evac.localize.errors import LocalizeError
from evac.localize.evaluate import evaluate, funnel
from evac.localize.localizer import LOCALIZER_CONFS, Localizer
from evac.localize.run import LocalizeMode, localize_footage
from evac.mapping.frames import named_poses, open_footage


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac localize``."""
    parser = subparsers.add_parser(
        "localize", help="localize footage against a map bundle (TUM trajectory, accuracy report)",
        description="Localize every frame of a video or image folder against a map bundle. Writes the "
                    "localized frames as a TUM trajectory (failed frames are absent) and, with --gt, "
                    "compares with ground truth (printed; --report writes it as JSON).")
    add_map_argument(parser, positional_alias=True)
    parser.add_argument("--footage", required=True, type=Path, metavar="VIDEO|DIR",
                        help="video file or folder of frames")
    parser.add_argument("--camera", required=True, type=Path, metavar="CAMERA.yaml",
                        help="intrinsics, OpenCV FileStorage YAML")
    parser.add_argument("--mode", choices=[m.value for m in LocalizeMode], default=LocalizeMode.RELOCALIZE.value,
                        help="relocalize: every frame on its own; track: the footage is one device's stream")
    truth = parser.add_mutually_exclusive_group()
    truth.add_argument("--gt", type=Path, metavar="GT.txt", help="ground-truth TUM trajectory of the footage")
    truth.add_argument("--gt-kapture", type=Path, metavar="KAPTURE_DIR",
                       help="ground-truth poses from a kapture folder (sensors/trajectories.txt, tied to the frames by "
                       "the image file names of sensors/records_camera.txt)")
    parser.add_argument("--device-poses", type=Path, metavar="POSES.txt",
                        help="with --mode track: the device's own camera poses (TUM, e.g. its visual-inertial "
                        "odometry): its motion predicts each frame and places frames the map cannot, for a few "
                        "seconds from the last visual fix")
    parser.add_argument("--out", required=True, type=Path, metavar="OUT.txt", help="output TUM trajectory")
    add_report_argument(parser, help="write the accuracy report as JSON to this file (needs --gt)")
    add_conf_arguments(parser, LOCALIZER_CONFS, what="localizer")
    parser.add_argument("--fps", type=float, default=30.0,
                        help="frame rate of an image folder that carries no timestamps")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV / faiss threads")
    add_json_switch(parser, help="print the summary (the report, with --gt) as JSON on stdout")
    add_quiet_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Localize, write the trajectory, and report."""
    if args.report is not None and args.gt is None and args.gt_kapture is None:
        raise LocalizeError("--report needs --gt or --gt-kapture (the report compares with ground truth)")
    if args.device_poses is not None and args.mode != LocalizeMode.TRACK.value:
        raise LocalizeError("--device-poses needs --mode track (relocalization treats every frame on its own)")
    config = resolve_conf(args, LOCALIZER_CONFS)
    cv2.setNumThreads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    camera = read_camera(args.camera)
    footage = open_footage(args.footage, fps=args.fps)
    truth = read_tum(args.gt) if args.gt is not None else None
    if args.gt_kapture is not None:
        truth = named_poses(footage, read_kapture(args.gt_kapture), source=args.gt_kapture)
    device_poses = read_tum(args.device_poses) if args.device_poses is not None else None
    localizer = Localizer(args.map, config=config)
    result = localize_footage(localizer, footage, camera, mode=LocalizeMode(args.mode), device_poses=device_poses,
                              progress=not args.quiet)
    write_tum(args.out, result.trajectory)
    summary = {"frames": result.frames, "localized": len(result.trajectory), "odometry": int(result.odometry.sum())}
    if truth is not None:
        summary = evaluate(result.trajectory, truth, frames=result.frames, ms_per_frame=result.ms_per_frame).to_json()
        summary["funnel"], per_frame = funnel(result.stages, result.timestamps, result.candidates, result.trajectory,
                                              truth, localizer.world.bundle.keyframe_poses)
        summary["odometry"] = int(result.odometry.sum())
        for record, by_odometry in zip(per_frame, result.odometry):
            record["odometry"] = bool(by_odometry)
        if args.report is not None:
            write_json(args.report, summary | {"per_frame": per_frame})
    print_result(summary, as_json=args.json)
    return 0
