"""``evac floorplan check`` and ``evac floorplan import``."""

from __future__ import annotations

import argparse
import sys

from evac.core.arguments import add_floorplan_argument, add_json_switch, add_plot_argument, print_result, subcommand_group
from evac.floorplan import check
from evac.floorplan.io import read

GROUP_HELP = "floorplans: check and import building maps"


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


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac floorplan check`` and ``evac floorplan import``."""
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
