"""Argument-parsing helpers shared by every package's ``commands`` module."""

from __future__ import annotations

import argparse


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
