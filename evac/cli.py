"""The ``evac`` command: one subcommand per job.

Each package that offers a job has a ``commands`` module with
``register(subparsers)``, which adds its subparser(s) and sets ``func`` to a
function taking the parsed arguments and returning an exit code. Errors meant
for the user are :class:`evac.errors.EvacError`: printed as one line on stderr,
exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from evac.errors import EvacError

COMMAND_MODULES: list[str] = [
    "evac.demo",
    "routing.commands",
    "mapping.commands",
    "localize.commands",
    "sim.commands",
    "server.commands",
    "synth.commands",
]


def subcommand_group(subparsers: argparse._SubParsersAction, name: str, *,
                     help: str) -> argparse._SubParsersAction:
    """The subparsers of a parent command such as ``bench``, created on first use.

    Lets several packages add e.g. ``evac bench routing`` and ``evac bench localize``.
    """
    if name not in subparsers.choices:
        group = subparsers.add_parser(name, help=help, description=help)
        children = group.add_subparsers(dest=f"{name}_command", metavar="TARGET")
        children.required = True
        group.set_defaults(_children=children)
    return subparsers.choices[name].get_default("_children")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="evac",
        description="Congestion-aware indoor evacuation with AR devices: "
        "map a building, localize devices, route everyone to the exits.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except EvacError as err:
        print(f"evac: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("evac: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
