"""Argument-parsing helpers shared by every package's ``commands`` module: one grammar for every command.

- inputs: the floorplan is always ``--floorplan FILE.yaml``, a map bundle always ``--map DIR``;
- ``--json`` is a switch everywhere: print the result as JSON on stdout (a text summary otherwise);
- file outputs: ``--out PATH`` (the command's main output), ``--report FILE.json`` (a JSON report),
  ``--plot FILE.png`` (a picture);
- ``--quiet``: no progress bars (there are none anyway when stderr is not a terminal, see
  :mod:`evac.core.progress`);
- ``--conf NAME`` / ``--config FILE.yaml``: a named preset and a file of overrides
  (:mod:`evac.core.confs`).

Old spellings (a positional floorplan or map, ``--json PATH``) keep working and print one line
``evac: warning: <old> is deprecated; use <new>`` on stderr. Usage errors are one line too, with
exit code 2 (:class:`EvacArgumentParser`). Every option's help shows its default
(:class:`HelpFormatter`).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Mapping
from enum import Enum
from pathlib import Path
from typing import Any

from evac.core.confs import resolve

FLOORPLAN_METAVAR = "FILE.yaml"
MAP_METAVAR = "DIR"

Hook = Callable[[argparse.ArgumentParser, argparse.Namespace], None]


def warn(message: str) -> None:
    """One ``evac: warning: ...`` line on stderr."""
    print(f"evac: warning: {message}", file=sys.stderr)


def default_text(value: Any) -> str | None:
    """How a default is shown in help (None: not shown): lists comma-separated as they are typed."""
    if value is None or value is False or value is True or value is argparse.SUPPRESS or value == "":
        return None
    if isinstance(value, Enum):
        return str(value.value)
    if isinstance(value, (list, tuple)):
        return ",".join(default_text(v) or "" for v in value)
    return str(value)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with every option's default after its help (unless the help names it,
    or it is None or a switch's False), and ``--json`` shown as the switch it is."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        if not action.option_strings or re.search(r"\(default\b|%\(default\)", help_text):
            return help_text
        shown = default_text(action.default)
        if shown is None:
            return help_text
        return f"{help_text} (default: {shown.replace('%', '%%')})"

    def _format_action_invocation(self, action: argparse.Action) -> str:
        if isinstance(action, _SwitchTakingOldValue):
            return ", ".join(action.option_strings)
        return super()._format_action_invocation(action)

    def _format_args(self, action: argparse.Action, default_metavar: str) -> str:
        if isinstance(action, _SwitchTakingOldValue):
            return ""
        return super()._format_args(action, default_metavar)

    def _format_usage(self, usage, actions, groups, prefix) -> str:
        text = super()._format_usage(usage, actions, groups, prefix).replace(" ]", "]")
        for action in actions:  # required options that argparse cannot require (they have a positional alias)
            if getattr(action, "required_in_usage", False):
                shown = f"{action.option_strings[0]} {action.metavar}"
                text = text.replace(f"[{shown}]", shown)
        return text


class EvacArgumentParser(argparse.ArgumentParser):
    """The parser of ``evac`` and of every subcommand (subparsers inherit the class).

    - usage errors are one line on stderr (``evac route: error: ... (see 'evac route --help')``), exit 2;
    - :attr:`after_parse` hooks run on the namespace once this parser's arguments are parsed (they
      resolve deprecated spellings and check what argparse cannot);
    - help shows defaults (:class:`HelpFormatter`).
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.after_parse: list[Hook] = []

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        for hook in self.after_parse:
            hook(self, namespace)
        return namespace, extras

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _hooks(parser: argparse.ArgumentParser) -> list[Hook]:
    hooks = getattr(parser, "after_parse", None)
    if hooks is None:
        raise TypeError(f"{parser.prog}: the shared arguments need an EvacArgumentParser")
    return hooks


def subcommand_group(subparsers: argparse._SubParsersAction, name: str, *,
                     help: str) -> argparse._SubParsersAction:
    """The subparsers of a parent command such as ``bench``, created on first use.

    Lets several packages add e.g. ``evac bench routing`` and ``evac bench synth``.
    """
    if name not in subparsers.choices:
        group = subparsers.add_parser(name, help=help, description=help)
        children = group.add_subparsers(dest=f"{name}_command", metavar="TARGET")
        children.required = True
        group.set_defaults(_children=children)
    return subparsers.choices[name].get_default("_children")


# --- inputs ---------------------------------------------------------------------------------------------------


def add_floorplan_argument(parser: argparse.ArgumentParser, *, required: bool = True, positional_alias: bool = False,
                           help: str = "floorplan YAML (occupancy image, resolution, origin, exits)") -> None:
    """``--floorplan FILE.yaml`` (``args.floorplan``, a Path).

    Arguments:
        positional_alias: also accept the floorplan positionally, as the command used to (deprecated:
            warns once).
    """
    _add_input(parser, "--floorplan", dest="floorplan", metavar=FLOORPLAN_METAVAR, help=help, required=required,
               positional_alias=positional_alias)


def add_map_argument(parser: argparse.ArgumentParser, *, required: bool = True, positional_alias: bool = False,
                     help: str = "map bundle folder (from 'evac map build')") -> None:
    """``--map DIR`` (``args.map``, a Path); ``positional_alias`` as in :func:`add_floorplan_argument`."""
    _add_input(parser, "--map", dest="map", metavar=MAP_METAVAR, help=help, required=required,
               positional_alias=positional_alias)


def _add_input(parser: argparse.ArgumentParser, flag: str, *, dest: str, metavar: str, help: str, required: bool,
               positional_alias: bool) -> None:
    if not positional_alias:
        parser.add_argument(flag, dest=dest, metavar=metavar, type=Path, required=required, default=None, help=help)
        return
    action = parser.add_argument(flag, dest=dest, metavar=metavar, type=Path, default=None, help=help)
    action.required_in_usage = required
    hidden = f"_positional_{dest}"
    parser.add_argument(hidden, nargs="?", type=Path, default=None, metavar=metavar, help=argparse.SUPPRESS)

    def take_positional(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
        old = vars(args).pop(hidden, None)
        if old is not None:
            if getattr(args, dest) is not None:
                parser.error(f"{flag} {getattr(args, dest)} and {old} given: give only {flag}")
            warn(f"'{parser.prog} {old}' is deprecated; use '{parser.prog} {flag} {old}'")
            setattr(args, dest, old)
        if required and getattr(args, dest) is None:
            parser.error(f"the following arguments are required: {flag}")

    _hooks(parser).append(take_positional)


def add_allow_leaks_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-leaks`` (``args.allow_leaks``): use a floorplan whose walkable space reaches the map's edge."""
    parser.add_argument("--allow-leaks", action="store_true",
                        help="use the floorplan even though its walkable space leaks to the outside (free cells "
                        "reach the map's edge away from the exits; see 'evac floorplan check')")


def add_conf_arguments(parser: argparse.ArgumentParser, confs: Mapping[str, Any], *, what: str) -> None:
    """``--conf NAME`` (a preset of ``confs``) and ``--config FILE.yaml`` (overrides on top of it).

    Read them with :func:`resolve_conf`.
    """
    parser.add_argument("--conf", metavar="NAME", default="default",
                        help=f"named {what} preset, one of: {', '.join(confs)}")
    parser.add_argument("--config", metavar="FILE.yaml", type=Path, default=None,
                        help=f"YAML (or JSON) file overriding fields of the {what} preset: nested mappings for "
                        "nested settings; unknown keys and wrong types are refused")


def resolve_conf(args: argparse.Namespace, confs: Mapping[str, Any]) -> Any:
    """The config ``--conf`` and ``--config`` describe (:func:`evac.core.confs.resolve`)."""
    return resolve(confs, args.conf, args.config)


# --- outputs --------------------------------------------------------------------------------------------------


class _SwitchTakingOldValue(argparse.Action):
    """``--json``: a switch, that still takes the path it used to take (``--json OUT``, deprecated)."""

    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs="?", const=True, default=False, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if values is True:
            setattr(namespace, self.dest, True)
        else:
            setattr(namespace, f"_old_{self.dest}_path", values)


def add_json_switch(parser: argparse.ArgumentParser, *, help: str = "print the result as JSON on stdout",
                    path_alias: bool = False) -> None:
    """``--json``: print the result as JSON on stdout (``args.json``).

    Arguments:
        path_alias: the command used to take ``--json OUT`` for its report file: a value after ``--json``
            is taken as ``--report OUT`` (deprecated: warns once). Add :func:`add_report_argument` too.
    """
    if not path_alias:
        parser.add_argument("--json", action="store_true", help=help)
        return
    parser.add_argument("--json", action=_SwitchTakingOldValue, help=help)

    def take_path(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
        old = vars(args).pop("_old_json_path", None)
        if old is None:
            return
        if Path(old).suffix.lower() in (".yaml", ".yml", ".png"):
            parser.error(f"--json takes no value; {old} is not a report file (the floorplan is --floorplan)")
        if args.report is not None:
            parser.error(f"--json {old} and --report {args.report} given: give only --report")
        warn(f"'--json {old}' is deprecated; use '--report {old}'")
        args.report = Path(old)

    _hooks(parser).append(take_path)


def add_report_argument(parser: argparse.ArgumentParser, *, help: str = "also write the result as JSON to this file",
                        required: bool = False) -> None:
    """``--report FILE.json`` (``args.report``, a Path or None)."""
    parser.add_argument("--report", metavar="FILE.json", type=Path, default=None, required=required, help=help)


def add_plot_argument(parser: argparse.ArgumentParser, *, help: str) -> None:
    """``--plot FILE.png`` (``args.plot``, a Path or None)."""
    parser.add_argument("--plot", metavar="FILE.png", type=Path, default=None, help=help)


def add_quiet_argument(parser: argparse.ArgumentParser, *,
                       help: str = "no progress bars (none are drawn anyway when stderr is not a terminal or "
                       "TQDM_DISABLE=1)") -> None:
    """``--quiet`` / ``-q`` (``args.quiet``): no progress bars."""
    parser.add_argument("--quiet", "-q", action="store_true", help=help)


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def print_result(result: Any, *, as_json: bool, text: str | None = None) -> None:
    """Print a command's result on stdout: JSON with ``--json``, else ``text`` (default: ``key: value`` lines)."""
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(text if text is not None else "\n".join(text_lines(result)))


def text_lines(result: Any, prefix: str = "") -> list[str]:
    """``key: value`` lines of a (nested) dict, nested keys joined with dots; a list of dicts one line each."""
    if isinstance(result, Mapping):
        lines = []
        for key, value in result.items():
            if isinstance(value, Mapping) and value:
                lines += text_lines(value, f"{prefix}{key}.")
            else:
                lines.append(f"{prefix}{key}: {_text(value)}")
        return lines
    if isinstance(result, list) and all(isinstance(item, Mapping) for item in result):
        return [", ".join(f"{k}={_text(v)}" for k, v in item.items()) for item in result]
    return [f"{prefix.rstrip('.')}{': ' if prefix else ''}{_text(result)}"]


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)


# --- value types ----------------------------------------------------------------------------------------------


def unit_interval(text: str) -> float:
    """argparse type: a number in [0, 1] (beta)."""
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a number >= 0 (the density gain gamma)."""
    value = _number(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a number > 0 (rates, times)."""
    value = _number(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def int_list(text: str) -> list[int]:
    """argparse type: comma-separated positive integers."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def positive_int(text: str) -> int:
    """argparse type: one integer >= 1."""
    values = int_list(text)
    if len(values) != 1:
        raise argparse.ArgumentTypeError(f"expected one positive integer, got {text!r}")
    return values[0]


def random_seed(text: str) -> int:
    """argparse type: a random seed, an integer in 0..2^32-1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..2^32-1, got {text}")
    return value


def add_step_cost_arguments(parser: argparse.ArgumentParser, *, beta: float, gamma: float) -> None:
    """``--beta`` and ``--gamma`` of the congestion-aware step cost (defaults passed in:
    :data:`evac.routing.grid.BETA`, :data:`evac.density.kernel.GAMMA`)."""
    parser.add_argument("--beta", type=unit_interval, default=beta,
                        help="weight of distance against density in the step cost, in [0, 1] (1: distance only)")
    parser.add_argument("--gamma", type=non_negative_float, default=gamma,
                        help="gain of the density kernel (people -> density map)")
