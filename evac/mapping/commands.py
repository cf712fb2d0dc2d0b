"""``evac map build`` and ``evac map info``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from evac.core.arguments import subcommand_group
from evac.core.trajectory import Trajectory, write_tum
from evac.mapping.build import main as build_main
from evac.mapping.bundle import load_bundle, read_manifest


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``map`` command group."""
    commands = subcommand_group(subparsers, "map", help="build and inspect visual maps of a building")

    build = commands.add_parser("build", help="footage -> map bundle aligned to the floorplan")
    build.add_argument("--footage", required=True, help="video file or folder of frames")
    build.add_argument("--camera", required=True, help="OpenCV YAML intrinsics")
    build.add_argument("--floorplan", required=True, help="floorplan YAML")
    build.add_argument("--device-poses", help="TUM poses of the recording device (known-pose triangulation)")
    build.add_argument("--anchors", help="CSV frame,x,y: floorplan positions at some frames (>= 2)")
    build.add_argument("--out", required=True, help="map bundle folder to write")
    build.add_argument("--no-plot", action="store_true", help="skip the overview PNG")
    build.add_argument("--json", action="store_true", help="print the summary as JSON")
    build.set_defaults(func=run_build)

    info = commands.add_parser("info", help="manifest and statistics of a map bundle")
    info.add_argument("mapdir", help="map bundle folder")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.add_argument("--keyframes", metavar="OUT_TUM", help="export keyframe poses (source-frame timestamps)")
    info.set_defaults(func=run_info)


def run_build(args: argparse.Namespace) -> int:
    """Build a map and print its summary."""
    report = build_main(args.footage, args.camera, args.floorplan, args.out, device_poses=args.device_poses,
                        anchors=args.anchors, plot=not args.no_plot)
    summary = {"out": str(report.out), "frames": report.frames, "keyframes": report.keyframes,
               "map_points": report.map_points, "mean_reprojection_px": _finite(report.mean_reprojection_px),
               "alignment_residual_m": _finite(report.alignment_residual_m),
               "build_seconds": round(report.build_seconds, 2),
               "plot": str(report.plot) if report.plot else None}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"map bundle {report.out}: {report.keyframes} keyframes from {report.frames} frames, "
              f"{report.map_points} map points, mean reprojection {report.mean_reprojection_px:.2f} px, "
              f"wall alignment residual {report.alignment_residual_m:.3f} m, {report.build_seconds:.1f} s"
              + (f"; overview {report.plot}" if report.plot else ""))
    return 0


def run_info(args: argparse.Namespace) -> int:
    """Print a bundle's manifest and statistics; optionally export its keyframe trajectory."""
    bundle = load_bundle(args.mapdir)  # validates every file, not just the manifest
    info = info_dict(read_manifest(args.mapdir))
    if args.keyframes:
        write_tum(args.keyframes, Trajectory(timestamps=bundle.keyframe_timestamps, poses=bundle.keyframe_poses))
        info["keyframes_tum"] = str(Path(args.keyframes))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        for key, value in info.items():
            print(f"{key}: {value}")
    return 0


def info_dict(manifest: dict) -> dict:
    """The ``evac map info`` JSON: counts, statistics, alignment and identity of a bundle."""
    counts, stats, alignment = manifest["counts"], manifest.get("stats", {}), manifest.get("alignment", {})
    return {
        "keyframes": counts["keyframes"],
        "map_points": counts["map_points"],
        "mean_reprojection_px": _finite(stats.get("mean_reprojection_px")),
        "alignment_residual_m": _finite(stats.get("alignment_residual_m")),
        "build_seconds": _finite(stats.get("build_seconds")),
        "features": counts["features"],
        "observations": counts["observations"],
        "covisibility_edges": counts["covisibility_edges"],
        "words": counts["words"],
        "alignment_method": alignment.get("method"),
        "anchor_rmse_m": _finite(alignment.get("anchor_rmse_m")),
        "format_version": manifest["format_version"],
        "floorplan_checksum": manifest["floorplan_checksum"],
        "camera": manifest["camera"],
    }


def _finite(value):
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None
