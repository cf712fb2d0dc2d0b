"""``evac floorplan check``, ``evac floorplan import`` and ``evac floorplan generate``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from evac.core.arguments import (add_floorplan_argument, add_json_switch, add_plot_argument, positive_float,
                                 print_result, random_seed, subcommand_group)
from evac.core.errors import EvacError
from evac.floorplan import check
from evac.floorplan.importer import (ImportConfig, Outside, UnknownAs, import_dxf, import_model,
                                    import_plan_image, import_slam_map)
from evac.floorplan.io import read, save
from evac.floorplan.model import Region

GROUP_HELP = "floorplans: check and import building maps"
PLAN_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
"""Images of plans ``evac floorplan import`` takes (with ``--scale``)."""
MODEL_SUFFIXES = {".glb", ".gltf", ".obj", ".ply", ".stl", ".off"}
"""3D models it slices (with ``--slice-height``; trimesh reads them)."""
MODEL_SCALE_M = 0.1
"""Metres per cell of a sliced model's or a DXF drawing's floorplan unless ``--scale`` says otherwise."""


def run_check(args: argparse.Namespace) -> int:
    """``evac floorplan check``: the problems (text or ``--json``), ``--plot``; exit 1 when routes would be wrong."""
    plan, occupancy = read(args.floorplan)
    problems = check.check(plan, occupancy)
    if args.plot is not None:
        check.plot(plan, problems, args.plot, occupancy)
        print(f"plot: {args.plot}", file=sys.stderr)
    print_result({"floorplan": str(args.floorplan), "problems": [p.to_json() for p in problems]},
                 as_json=args.json, text="\n".join(check.summary(problems)))
    return 1 if any(p.blocking for p in problems) else 0


class ImportSourceError(EvacError):
    """A source ``evac floorplan import`` cannot read."""


def exit_spec(text: str) -> Region:
    """argparse type: ``NAME:x0,y0,x1,y1`` (a rect in world metres)."""
    name, _, numbers = text.rpartition(":")
    try:
        x0, y0, x1, y1 = (float(v) for v in numbers.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME:x0,y0,x1,y1 (metres), got {text!r}") from None
    if not name or not (x1 > x0 and y1 > y0) or not np.isfinite([x0, y0, x1, y1]).all():
        raise argparse.ArgumentTypeError(f"expected NAME:x0,y0,x1,y1 with a name, x1 > x0 and y1 > y0, got {text!r}")
    return Region(name, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))


def scale_by_points(text: str) -> float:
    """argparse type: ``u0,v0,u1,v1,METRES`` (two pixels of a plan a known distance apart) -> metres per pixel."""
    try:
        u0, v0, u1, v1, metres = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected u0,v0,u1,v1,METRES (pixels and metres), got {text!r}") from None
    pixels = float(np.hypot(u1 - u0, v1 - v0))
    if not (pixels > 0 and metres > 0 and np.isfinite(metres)):
        raise argparse.ArgumentTypeError(f"the two points must differ and the distance be > 0, got {text!r}")
    return metres / pixels


def run_import(args: argparse.Namespace) -> int:
    """``evac floorplan import``: DIR/map.yaml + map.png, the exits (proposed ones listed), the check."""
    suffix = args.source.suffix.lower()
    config = ImportConfig(unknown_as=UnknownAs(args.unknown_as), outside=Outside(args.outside),
                          door_width_m=args.door_width)
    names = [region.name for region in args.exit]
    if len(set(names)) != len(names):
        raise ImportSourceError(f"exit names must be unique, got {names}")
    if suffix in (".yaml", ".yml"):
        imported = import_slam_map(args.source, exits=tuple(args.exit), config=config)
    elif suffix == ".dxf":
        imported = import_dxf(args.source, scale_m=args.scale or MODEL_SCALE_M, layers=tuple(args.layers),
                              exits=tuple(args.exit), config=config)
    elif suffix in MODEL_SUFFIXES:
        if args.slice_height is None:
            raise ImportSourceError(f"{args.source}: a 3D model needs --slice-height (m above its floor)")
        imported = import_model(args.source, slice_height_m=args.slice_height, scale_m=args.scale or MODEL_SCALE_M,
                                up=args.up, exits=tuple(args.exit), config=config)
    elif suffix in PLAN_SUFFIXES:
        scale = args.scale or args.scale_by
        if scale is None:
            raise ImportSourceError(f"{args.source}: an image of a plan needs --scale (metres per pixel) or "
                                    "--scale-by (two pixels a known distance apart)")
        imported = import_plan_image(args.source, scale_m=scale, exits=tuple(args.exit), config=config)
    else:
        raise ImportSourceError(f"{args.source}: give a SLAM map's map_server YAML, an image of a plan "
                                f"({', '.join(sorted(PLAN_SUFFIXES))}) with --scale, or a 3D model "
                                f"({', '.join(sorted(MODEL_SUFFIXES))}) with --slice-height, or a DXF drawing")
    written = save(imported.plan, args.out / "map.yaml")
    problems = check.check(imported.plan)
    if args.plot is not None:
        check.plot(imported.plan, problems, args.plot)
    result = {
        "floorplan": str(written),
        "exits": [{"name": r.name, "rect": [round(v, 3) for v in r.bounds]} for r in imported.plan.exits],
        "exits_proposed": imported.proposed,
        "bridged_gaps_m": round(imported.bridged_m, 3),
        "outside_free_m2": round(imported.outside_m2, 2),
        "dropped_specks_m2": round(imported.dropped_m2, 2),
        "free_m2": round(imported.plan.free_area_m2, 2),
        "problems": [p.to_json() for p in problems],
    }
    print_result(result, as_json=args.json, text="\n".join(_import_lines(result, problems)))
    return 1 if any(p.blocking for p in problems) else 0


def _import_lines(result: dict, problems: list[check.Problem]) -> list[str]:
    lines = [f"floorplan: {result['floorplan']} ({result['free_m2']} m2 walkable; free space outside the "
             f"building made wall: {result['outside_free_m2']} m2; wall gaps up to {result['bridged_gaps_m']} m "
             "bridged for the outline)"]
    if result["exits_proposed"]:
        lines.append("exits proposed (openings of the outer wall): check them, then confirm or correct with "
                     + " ".join(f"--exit {e['name']}:{','.join(f'{v:g}' for v in e['rect'])}" for e in result["exits"]))
    else:
        lines += [f"exit {e['name']}: {e['rect']}" for e in result["exits"]]
    return lines + check.summary(problems)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac floorplan check``, ``evac floorplan import`` and ``evac floorplan generate``."""
    group = subcommand_group(subparsers, "floorplan", help=GROUP_HELP)
    checker = group.add_parser(
        "check", help="find the problems of a floorplan that would make routes wrong",
        description="Checks a map_server YAML (exits optional) for free space connected to the map's edge "
        "(the outside, or a wall gap), unknown grey classified as free, exits off the floor, free cells that "
        "reach no exit and walls one cell thick; each with its position in metres. Exit code 1 when a problem "
        "makes routes wrong (leaks, unknown as free, missing or misplaced exits), else 0.")
    add_floorplan_argument(checker, help="floorplan or ROS map_server YAML to check")
    add_json_switch(checker, help='print {"floorplan", "problems": [{"kind", "detail", "where": [x, y], "cells", '
                    '"blocking"}]} as JSON on stdout')
    add_plot_argument(checker, help="draw free, walls, unknown, exits, doors and the problems to this PNG")
    checker.set_defaults(func=run_check)

    importer = group.add_parser(
        "import", help="import a SLAM map (ROS map_server YAML + PGM/PNG) or an image of a plan as a floorplan",
        description="Reads a map_server map (grey or colour image; large uniform grey areas that the "
        "thresholds call free count as unknown) or an image of a plan (dark lines are walls; --scale), finds the building's outline (its walls and exits, gaps narrower "
        "than --door-width bridged), makes everything outside it wall, and writes OUT/map.yaml + map.png with "
        "the exits. Without --exit, the openings of the outer wall are proposed as exits, for you to confirm. "
        "Runs 'evac floorplan check' on the result: exit code 1 when it finds a problem that makes routes wrong.")
    importer.add_argument("source", type=Path, metavar="SOURCE",
                          help="map_server YAML of a SLAM map, an image of a plan (PNG/JPEG, with --scale), a DXF "
                          "drawing, or a 3D model (glTF/OBJ/PLY/STL, with --slice-height)")
    importer.add_argument("--scale", type=positive_float, default=None, metavar="M",
                          help="metres per pixel of an image of a plan (its lower-left corner is the origin), or per "
                          f"cell of a DXF drawing's or sliced 3D model's floorplan (default for those: {MODEL_SCALE_M})")
    importer.add_argument("--scale-by", type=scale_by_points, default=None, metavar="u0,v0,u1,v1,M",
                          help="the scale of an image of a plan from two of its pixels (column, row) M metres apart")
    importer.add_argument("--slice-height", type=positive_float, default=None, metavar="M",
                          help="cut a 3D model (glTF/OBJ/PLY/STL) this high above its lowest point; the cut is the walls")
    importer.add_argument("--up", choices=["z", "y"], default="z",
                          help="the 3D model's up axis (glTF files are y-up)")
    importer.add_argument("--layers", type=lambda text: [v for v in text.split(",") if v], default=[],
                          metavar="NAME,...", help="the DXF layers that hold walls (default: those named *wall*, "
                          "else all)")
    importer.add_argument("--out", type=Path, required=True, metavar="DIR",
                          help="folder for map.yaml and map.png")
    importer.add_argument("--exit", type=exit_spec, action="append", default=[], metavar="NAME:x0,y0,x1,y1",
                          help="an exit as a rect in world metres, over the door in the outer wall; repeat for "
                          "each (default: the source's exits, else proposed openings)")
    importer.add_argument("--unknown-as", choices=[u.value for u in UnknownAs], default=UnknownAs.WALL.value,
                          help="what unknown cells inside the building become")
    importer.add_argument("--outside", choices=[o.value for o in Outside], default=Outside.AUTO.value,
                          help="auto: everything outside the building's outline becomes wall; none: keep the map")
    importer.add_argument("--door-width", type=positive_float, default=ImportConfig().door_width_m, metavar="M",
                          help="wall gaps narrower than this (m) are closed, except at the exits")
    add_json_switch(importer, help="print the result (floorplan, exits, problems) as JSON on stdout")
    add_plot_argument(importer, help="draw the imported floorplan, its exits and problems to this PNG")
    importer.set_defaults(func=run_import)

    from evac.floorplan.generate import FloorKind

    generate = group.add_parser(
        "generate", help="draw a varied, plausible test floor (rooms, corridors, halls, doors, 2-5 exits)",
        description="Draw a floorplan of the given kind: corridors, rows of rooms of many sizes with doors, an "
        "open hall, 2-5 exits in the outer wall. The same kind and seed always give the same floor.")
    generate.add_argument("--kind", required=True, choices=[k.value for k in FloorKind],
                          help="office (one spine, small rooms), school (two corridors, classrooms, a gym), hall "
                          "(one large hall, side rooms), mixed")
    generate.add_argument("--seed", type=random_seed, default=0, help="random seed of the layout")
    generate.add_argument("--out", required=True, type=Path, metavar="DIR",
                          help="folder to write map.yaml and map.png into")
    add_json_switch(generate, help="print the floor's summary as JSON on stdout")
    generate.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    """``evac floorplan generate``: draw the floor, write it and print its summary."""
    from evac.floorplan.generate import generate

    plan = generate(args.kind, args.seed)
    written = save(plan, args.out / "map.yaml")
    width, height = plan.size_m
    summary = {"out": str(written), "name": plan.name, "width_m": width, "height_m": height,
               "free_area_m2": round(plan.free_area_m2, 2), "exits": plan.exit_names(), "doors": len(plan.doors),
               "checksum": plan.checksum()}
    print_result(summary, as_json=args.json,
                 text=f"{written}: {plan.name}, {width:g} m x {height:g} m, {plan.free_area_m2:.0f} m2 free, "
                 f"{len(plan.doors)} doors, exits {', '.join(plan.exit_names())}")
    return 0
