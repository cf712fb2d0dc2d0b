"""``evac map build``, ``evac map import``, ``evac map info``, ``evac map export`` and ``evac calibrate``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evac.core.arguments import (add_conf_arguments, add_floorplan_argument, add_json_switch, add_map_argument,
                                 add_quiet_argument, positive_float, positive_int, print_result, resolve_conf,
                                 subcommand_group, warn)
from evac.core.confs import to_dict
from evac.core.trajectory import Trajectory, write_tum
from evac.mapping.build import BUILD_CONFS, MapBuildError, build_config_of
from evac.mapping.build import main as build_main
from evac.mapping.bundle import load_bundle, read_manifest


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``map`` command group and ``calibrate``."""
    calibrate = subparsers.add_parser(
        "calibrate", help="intrinsics from footage of an OpenCV chessboard or ChArUco board",
        description="Finds the board's inner corners in up to --max-frames evenly spaced frames of a video "
        "or image folder, fits the pinhole intrinsics and distortion (OpenCV), and writes the OpenCV FileStorage "
        "YAML the other commands take as --camera.")
    calibrate.add_argument("footage", type=Path, metavar="VIDEO|DIR", help="video file or folder of frames")
    calibrate.add_argument("--board", default="9x6", metavar="COLSxROWS", help="inner corners along the two sides")
    calibrate.add_argument("--square", type=positive_float, default=0.025, metavar="M", help="square side (m)")
    calibrate.add_argument("--charuco", metavar="DICT", default=None,
                           help="a ChArUco board with this ArUco dictionary (e.g. DICT_5X5_100) instead of a chessboard")
    calibrate.add_argument("--marker", type=positive_float, default=None, metavar="M",
                           help="ChArUco marker side (m; default 0.7 of the square)")
    calibrate.add_argument("--max-frames", type=positive_int, default=60, metavar="N",
                           help="frames looked at, evenly spaced over the footage")
    calibrate.add_argument("--out", required=True, type=Path, metavar="CAMERA.yaml", help="intrinsics file to write")
    add_json_switch(calibrate, help="print the intrinsics and fit as JSON on stdout")
    calibrate.set_defaults(func=run_calibrate)

    commands = subcommand_group(subparsers, "map", help="build and inspect visual maps of a building")

    build = commands.add_parser("build", help="footage -> map bundle aligned to the floorplan",
                                description="Build a visual map (keyframes, ORB features, 3-D points, vocabulary) "
                                "from a walkthrough and align it to the floorplan. Needs --device-poses (known-pose "
                                "triangulation) or --anchors (structure from motion placed by >= 2 anchors), or both.")
    build.add_argument("--footage", required=True, type=Path, metavar="VIDEO|DIR",
                       help="video file or folder of frames")
    build.add_argument("--camera", required=True, type=Path, metavar="CAMERA.yaml",
                       help="intrinsics: OpenCV FileStorage, ROS camera_info or plain YAML (fx, fy, cx, cy or K)")
    add_floorplan_argument(build, help="floorplan YAML the map is aligned to")
    build.add_argument("--device-poses", type=Path, metavar="POSES.txt|COLMAP_DIR",
                       help="TUM poses of the recording device (known-pose triangulation), or a COLMAP model "
                       "folder whose image poses (matched by file name or timestamp) the anchors place")
    build.add_argument("--poses-kapture", type=Path, metavar="KAPTURE_DIR",
                       help="the device poses from a kapture folder (sensors/trajectories.txt, tied to the frames by "
                       "the image file names of sensors/records_camera.txt), instead of --device-poses")
    build.add_argument("--anchors", type=Path, metavar="ANCHORS.csv",
                       help="CSV frame,x,y (or frame,x,y,z with the camera's height above the floor: >= 3 of "
                       "them place the map in 3D, up direction and height included): floorplan positions at some "
                       "frames (>= 2)")
    build.add_argument("--gravity-aligned", action="store_true",
                       help="the device poses are metric with z up against gravity (motion capture, a VIO "
                       "tracker's world frame): keep their up direction and height (no levelling, no floor detection)")
    build.add_argument("--floor-height", type=float, metavar="Z", default=None,
                       help="z of the floor in the device poses' frame (m): shift the map by -Z instead of "
                       "detecting the floor")
    _add_bundle_outputs(build, run_build)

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

    export = commands.add_parser("export", help="write a map bundle as a COLMAP model (and a PLY point cloud)",
                                 description="Writes the keyframes (PINHOLE camera, undistorted keypoints, poses in "
                                 "the floorplan frame) and map points with their tracks as a binary COLMAP model "
                                 "(cameras.bin, images.bin, points3D.bin) that COLMAP and pycolmap open.")
    add_map_argument(export)
    export.add_argument("--colmap", required=True, type=Path, metavar="OUT",
                        help="folder for the COLMAP model (created)")
    export.add_argument("--ply", type=Path, metavar="FILE.ply", default=None, help="also write the points as PLY")
    export.set_defaults(func=run_export)

    imported = commands.add_parser(
        "import", help="a COLMAP model plus its footage -> map bundle aligned to the floorplan",
        description="Builds a map bundle from a COLMAP model (cameras, images, points3D; text or binary) and the "
        "image folder it was made from: the model's registered images (matched to the frames by file name, else "
        "by the timestamp the name ends with) become the keyframes with the model's poses; ORB features are "
        "extracted, matched and triangulated as 'evac map build' does, the map is placed on the floorplan by "
        "--anchors or --transform, and self-checked like a built map.")
    imported.add_argument("--colmap", required=True, type=Path, metavar="MODEL_DIR",
                          help="the COLMAP model folder (e.g. from 'evac map export' or COLMAP's sparse/0)")
    imported.add_argument("--footage", required=True, type=Path, metavar="DIR",
                          help="folder of the frames the model's images are")
    add_floorplan_argument(imported, help="floorplan YAML the map is aligned to")
    imported.add_argument("--camera", type=Path, metavar="CAMERA.yaml", default=None,
                          help="intrinsics (default: the model's camera)")
    imported.add_argument("--anchors", type=Path, metavar="ANCHORS.csv",
                          help="CSV frame,x,y or frame,x,y,z placing the model's frame on the floorplan (as for "
                          "'evac map build'); with --transform they are only checked")
    imported.add_argument("--transform", metavar="FILE|identity", default=None,
                          help="the model-to-floorplan similarity: a 4x4 matrix file [s R | t], or 'identity' for a "
                          "model already in the floorplan frame (an 'evac map export'); heights are kept")
    _add_bundle_outputs(imported, run_import)


def _add_bundle_outputs(parser: argparse.ArgumentParser, run) -> None:
    """The options a command writing a map bundle shares (``map build``, ``map import``): --out, the build
    preset, --no-plot, --json, --quiet."""
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="map bundle folder to write")
    add_conf_arguments(parser, BUILD_CONFS, what="build")
    parser.add_argument("--no-plot", action="store_true", help="skip the overview PNG (DIR/overview.png)")
    add_json_switch(parser, help="print the summary as JSON on stdout")
    add_quiet_argument(parser)
    parser.set_defaults(func=run)


def run_build(args: argparse.Namespace) -> int:
    """Build a map and print its summary."""
    config = resolve_conf(args, BUILD_CONFS)
    conf = args.conf if args.config is None else f"{args.conf} + {args.config}"
    report = build_main(args.footage, args.camera, args.floorplan, args.out, device_poses=args.device_poses,
                        poses_kapture=args.poses_kapture, anchors=args.anchors, gravity_aligned=args.gravity_aligned,
                        floor_height_m=args.floor_height, config=config, conf=conf, plot=not args.no_plot,
                        progress=not args.quiet)
    return _print_build(args, report, conf)


def run_import(args: argparse.Namespace) -> int:
    """Import a COLMAP model and its footage as a map bundle; print its summary."""
    from evac.mapping.alignment import read_transform
    from evac.mapping.colmap import model_camera, model_frames, read_model
    from evac.mapping.frames import open_footage

    config = resolve_conf(args, BUILD_CONFS)
    conf = args.conf if args.config is None else f"{args.conf} + {args.config}"
    if args.anchors is None and args.transform is None:
        raise MapBuildError("the model's poses have their own origin, heading, up and scale: give --anchors or "
                            "--transform (identity for a model in the floorplan frame)")
    model = read_model(args.colmap)
    footage = open_footage(args.footage, fps=config.fps)
    frames, _ = model_frames(model, args.colmap, footage, tolerance_s=config.pose_tolerance_s)
    camera = args.camera if args.camera is not None else model_camera(model, args.colmap)
    report = build_main(args.footage, camera, args.floorplan, args.out, device_poses=args.colmap,
                        anchors=args.anchors, keyframe_frames=frames,
                        placement=None if args.transform is None else read_transform(args.transform),
                        config=config, conf=conf, plot=not args.no_plot, progress=not args.quiet)
    return _print_build(args, report, conf)


def _print_build(args: argparse.Namespace, report, conf: str) -> int:
    """Print a build's warnings and summary (text or ``--json``)."""
    for message in report.warnings:
        warn(message)
    summary = {"out": str(report.out), "conf": conf, "frames": report.frames, "keyframes": report.keyframes,
               "map_points": report.map_points, "mean_reprojection_px": _finite(report.mean_reprojection_px),
               "alignment_residual_m": _finite(report.alignment_residual_m),
               "build_seconds": round(report.build_seconds, 2), "floor_shift_m": round(report.floor_shift_m, 4),
               "warnings": list(report.warnings), "selfcheck": report.selfcheck,
               "plot": str(report.plot) if report.plot else None}
    print_result(summary, as_json=args.json,
                 text=f"map bundle {report.out} ({conf}): {report.keyframes} keyframes from {report.frames} frames, "
                 f"{report.map_points} map points, mean reprojection {report.mean_reprojection_px:.2f} px, "
                 f"wall alignment residual {report.alignment_residual_m:.3f} m, floor shift "
                 f"{report.floor_shift_m:+.3f} m, self-check passed, {report.build_seconds:.1f} s"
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


def run_calibrate(args: argparse.Namespace) -> int:
    """Calibrate a camera from chessboard footage; write OpenCV FileStorage intrinsics."""
    from evac.core.calibration import Board, calibrate, parse_board
    from evac.core.camera import write_camera
    from evac.mapping.frames import open_footage

    columns, rows = parse_board(args.board)
    footage = open_footage(args.footage)
    step = max(1, math.ceil(len(footage) / args.max_frames))
    images = (image for index, _, image in footage.frames() if index % step == 0)
    result = calibrate(images, Board(columns=columns, rows=rows, square_m=args.square, charuco=args.charuco,
                                     marker_m=args.marker))
    write_camera(args.out, result.camera)
    camera = result.camera
    summary = {"out": str(args.out), "views": result.views, "frames": result.frames, "rms_px": round(result.rms_px, 4),
               "width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy, "cx": camera.cx,
               "cy": camera.cy, "dist": camera.dist.tolist()}
    print_result(summary, as_json=args.json,
                 text=f"{args.out}: fx {camera.fx:.2f} fy {camera.fy:.2f} cx {camera.cx:.2f} cy {camera.cy:.2f} px, "
                 f"dist {np.round(camera.dist, 4).tolist()}, from {result.views} of {result.frames} frames, "
                 f"RMS reprojection {result.rms_px:.3f} px")
    return 0


def run_export(args: argparse.Namespace) -> int:
    """Write a bundle as a COLMAP model (and a PLY point cloud)."""
    from evac.mapping.colmap import export_colmap

    model = export_colmap(load_bundle(args.map), args.colmap, ply=args.ply)
    print(f"exported {model.num_images()} keyframes and {model.num_points3D()} points to the COLMAP model "
          f"{args.colmap}" + (f" and {args.ply}" if args.ply else ""))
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
        "fusion": stats.get("fusion"),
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
