"""``evac map build`` and ``evac map info``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from evac.core.arguments import (add_conf_arguments, add_floorplan_argument, add_json_switch, add_map_argument,
                                 add_quiet_argument, print_result, resolve_conf, subcommand_group)
from evac.core.confs import to_dict
from evac.core.trajectory import Trajectory, write_tum
from evac.mapping.build import BUILD_CONFS, build_config_of
from evac.mapping.build import main as build_main
from evac.mapping.bundle import load_bundle, read_manifest


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``map`` command group."""
    commands = subcommand_group(subparsers, "map", help="build and inspect visual maps of a building")

    build = commands.add_parser("build", help="footage -> map bundle aligned to the floorplan",
                                description="Build a visual map (keyframes, ORB features, 3-D points, vocabulary) "
                                "from a walkthrough and align it to the floorplan. Needs --device-poses (known-pose "
                                "triangulation) or --anchors (structure from motion placed by >= 2 anchors), or both.")
    build.add_argument("--footage", required=True, type=Path, metavar="VIDEO|DIR",
                       help="video file or folder of frames")
    build.add_argument("--camera", required=True, type=Path, metavar="CAMERA.yaml",
                       help="intrinsics, OpenCV FileStorage YAML")
    add_floorplan_argument(build, help="floorplan YAML the map is aligned to")
    build.add_argument("--device-poses", type=Path, metavar="POSES.txt",
                       help="TUM poses of the recording device (known-pose triangulation)")
    build.add_argument("--anchors", type=Path, metavar="ANCHORS.csv",
                       help="CSV frame,x,y: floorplan positions at some frames (>= 2)")
    build.add_argument("--out", required=True, type=Path, metavar="DIR", help="map bundle folder to write")
    add_conf_arguments(build, BUILD_CONFS, what="build")
    build.add_argument("--no-plot", action="store_true", help="skip the overview PNG (DIR/overview.png)")
    add_json_switch(build, help="print the summary as JSON on stdout")
    add_quiet_argument(build)
    build.set_defaults(func=run_build)

    extend = commands.add_parser(
        "extend", help="add a new walk to a map bundle without rebuilding it",
        description="Add a walk (a wing mapped later, a renovated corridor) to a map bundle: its keyframes are "
        "placed through the views it shares with the map, matched with the old keyframes near them, their points "
        "joined to the map's or triangulated; the covisibility graph and the BoW index are updated and the bundle "
        "is written atomically as its next revision. Needs the walk's device poses.")
    add_map_argument(extend, help="map bundle folder to extend (from 'evac map build')")
    extend.add_argument("--footage", required=True, type=Path, metavar="VIDEO|DIR", help="the new walk: video file "
                        "or folder of frames")
    extend.add_argument("--camera", required=True, type=Path, metavar="CAMERA.yaml",
                        help="its intrinsics, OpenCV FileStorage YAML")
    add_floorplan_argument(extend, help="floorplan YAML the map was built on (another floor is refused)")
    extend.add_argument("--device-poses", required=True, type=Path, metavar="POSES.txt",
                        help="TUM poses of the recording device for the new walk")
    extend.add_argument("--anchors", type=Path, metavar="ANCHORS.csv",
                        help="CSV frame,x,y of the new walk: checked against where the walk is placed")
    extend.add_argument("--out", type=Path, metavar="DIR", help="write the extended bundle here (default: over --map)")
    add_json_switch(extend, help="print the summary as JSON on stdout")
    add_quiet_argument(extend)
    extend.set_defaults(func=run_extend)

    info = commands.add_parser("info", help="manifest, statistics and build config of a map bundle",
                               description="Counts, statistics, alignment, identity and the build config "
                               "(preset and every setting) of a map bundle.")
    add_map_argument(info, positional_alias=True)
    add_json_switch(info, help="print the information as JSON on stdout")
    info.add_argument("--keyframes", type=Path, metavar="OUT.txt",
                      help="export keyframe poses as TUM (source-frame timestamps)")
    info.set_defaults(func=run_info)


def run_build(args: argparse.Namespace) -> int:
    """Build a map and print its summary."""
    config = resolve_conf(args, BUILD_CONFS)
    conf = args.conf if args.config is None else f"{args.conf} + {args.config}"
    report = build_main(args.footage, args.camera, args.floorplan, args.out, device_poses=args.device_poses,
                        anchors=args.anchors, config=config, conf=conf, plot=not args.no_plot,
                        progress=not args.quiet)
    summary = {"out": str(report.out), "conf": conf, "frames": report.frames, "keyframes": report.keyframes,
               "map_points": report.map_points, "mean_reprojection_px": _finite(report.mean_reprojection_px),
               "alignment_residual_m": _finite(report.alignment_residual_m),
               "build_seconds": round(report.build_seconds, 2), "selfcheck": report.selfcheck,
               "plot": str(report.plot) if report.plot else None}
    print_result(summary, as_json=args.json,
                 text=f"map bundle {report.out} ({conf}): {report.keyframes} keyframes from {report.frames} frames, "
                 f"{report.map_points} map points, mean reprojection {report.mean_reprojection_px:.2f} px, "
                 f"wall alignment residual {report.alignment_residual_m:.3f} m, self-check passed, "
                 f"{report.build_seconds:.1f} s"
                 + (f"; overview {report.plot}" if report.plot else ""))
    return 0


def run_extend(args: argparse.Namespace) -> int:
    """Extend a map with a walk and print what was added."""
    from dataclasses import asdict

    from evac.mapping.extend import extend_map

    report = extend_map(args.map, args.footage, args.camera, args.floorplan, device_poses=args.device_poses,
                        anchors=args.anchors, out=args.out, progress=not args.quiet)
    summary = {**asdict(report), "out": str(report.out)}
    print_result(summary, as_json=args.json,
                 text=f"map bundle {report.out} revision {report.revision}: +{report.keyframes_added} keyframes "
                 f"(placed by {report.shared_views} shared views, {report.placement_residual_m:.3f} m), "
                 f"+{report.points_added} map points, +{report.observations_added} observations of old points, "
                 f"self-check passed, {report.seconds:.1f} s")
    return 0


def run_info(args: argparse.Namespace) -> int:
    """Print a bundle's manifest, statistics and build config; optionally export its keyframe trajectory."""
    bundle = load_bundle(args.map)  # validates every file, not just the manifest
    info = info_dict(read_manifest(args.map))
    if args.keyframes:
        write_tum(args.keyframes, Trajectory(timestamps=bundle.keyframe_timestamps, poses=bundle.keyframe_poses))
        info["keyframes_tum"] = str(Path(args.keyframes))
    print_result(info, as_json=args.json)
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
        **_build_config_info(manifest),
    }


def _build_config_info(manifest: dict) -> dict:
    config, problem = build_config_of(manifest)
    shown = to_dict(config) if config is not None else manifest.get("build", {}).get("config")
    info = {"build_conf": manifest.get("build", {}).get("conf"), "build_config": shown}
    if problem is not None:
        info["build_config_note"] = problem
    return info


def _finite(value):
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None
