"""The ``evac`` command: one subcommand per job.

Each package that offers a job has a ``commands`` module with
``register(subparsers)``, which adds its subparser(s) and sets ``func`` to a
function taking the parsed arguments and returning an exit code. Every command
speaks one grammar (:mod:`evac.core.arguments`): ``--floorplan FILE.yaml``,
``--map DIR``, ``--json`` (print the result as JSON), ``--out``/``--report``/``--plot``
for files, ``--quiet``, ``--conf NAME``/``--config FILE.yaml`` for presets. Errors
meant for the user are :class:`evac.core.errors.EvacError` (and usage errors):
printed as one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from evac.core.arguments import EvacArgumentParser
from evac.core.errors import EvacError

EXIT_CODES = ("exit codes: 0 ok; 1 failure (the job ran but did not succeed, e.g. replay errors); 2 bad input "
              "(usage error, missing or invalid file or value), reported as one line on stderr; 130 interrupted.")

COMMANDS: dict[str, tuple[str, ...]] = {
    "demo": ("evac.harness.commands",),
    "floorplan": ("evac.floorplan.commands",),
    "route": ("evac.routing.commands",),
    "bench": ("evac.routing.commands", "evac.synth.commands"),
    "floorplan": ("evac.floorplan.commands",),
    "map": ("evac.mapping.commands",),
    "calibrate": ("evac.mapping.commands",),
    "localize": ("evac.localize.commands",),
    "simulate": ("evac.sim.commands",),
    "serve": ("evac.server.commands",),
    "replay": ("evac.harness.commands",),
    "synth": ("evac.synth.commands",),
}
"""Each subcommand and the modules that register it (and its children, for ``bench``)."""


def command_modules(argv: list[str]) -> list[str]:
    """The modules to import for this command line: only the named command's, else all.

    Importing a part pulls in heavy libraries (open3d, pycolmap, matplotlib), so
    ``evac route ...`` does not import the mapping stack.
    """
    named = next((arg for arg in argv if not arg.startswith("-")), None)
    if named is None and "--version" in argv:
        return []
    wanted = COMMANDS.get(named or "") or tuple(m for modules in COMMANDS.values() for m in modules)
    return list(dict.fromkeys(wanted))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser, with the subcommands ``argv`` needs (all of them when None)."""
    parser = EvacArgumentParser(
        prog="evac",
        description="Congestion-aware indoor evacuation with AR devices: "
        "map a building, localize devices, route everyone to the exits.",
        epilog=EXIT_CODES,
    )
    parser.add_argument("--version", action="version", version=f"evac {version()}",
                        help="print the installed version and exit")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in command_modules([] if argv is None else argv):
        importlib.import_module(name).register(subparsers)
    return parser


def version() -> str:
    """The installed distribution's version (``evac-ar``), else the package's ``__version__``."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as distribution_version

    try:
        return distribution_version("evac-ar")
    except PackageNotFoundError:
        from evac import __version__

        return __version__


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except EvacError as err:
        print(f"evac: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("evac: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
