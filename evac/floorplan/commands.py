"""``evac floorplan generate``: test floors nobody tuned on."""

from __future__ import annotations

import argparse
from pathlib import Path

from evac.core.arguments import add_json_switch, print_result, subcommand_group


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``floorplan`` command group."""
    from evac.floorplan.generate import FloorKind

    commands = subcommand_group(subparsers, "floorplan", help="make and check floorplans")
    generate = commands.add_parser(
        "generate", help="draw a varied, plausible test floor (rooms, corridors, halls, doors, 2-5 exits)",
        description="Draw a floorplan of the given kind: corridors, rows of rooms of many sizes with doors, an "
        "open hall, 2-5 exits in the outer wall. The same kind and seed always give the same floor.")
    generate.add_argument("--kind", required=True, choices=[k.value for k in FloorKind],
                          help="office (one spine, small rooms), school (two corridors, classrooms, a gym), hall "
                          "(one large hall, side rooms), mixed")
    generate.add_argument("--seed", type=int, default=0, help="random seed of the layout")
    generate.add_argument("--out", required=True, type=Path, metavar="DIR",
                          help="folder to write map.yaml and map.png into")
    add_json_switch(generate, help="print the floor's summary as JSON on stdout")
    generate.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    """Draw the floor, write it and print its summary."""
    from evac.floorplan.generate import generate
    from evac.floorplan.io import save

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
