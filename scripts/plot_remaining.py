"""People still inside over time, several ``remaining.csv`` of ``evac simulate`` in one plot (the
README's figure).

    python scripts/plot_remaining.py OUT.png "TITLE" LABEL=DIR/remaining.csv ... [--until SECONDS]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evac.sim.plots import plot_remaining


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("title")
    parser.add_argument("curves", nargs="+", metavar="LABEL=remaining.csv")
    parser.add_argument("--until", type=float, default=np.inf, help="last time shown, s")
    args = parser.parse_args()
    curves = {}
    for item in args.curves:
        label, path = item.split("=", 1)
        curve = np.loadtxt(path, delimiter=",", skiprows=1)
        curves[label] = curve[curve[:, 0] <= args.until]
    print(plot_remaining(curves, args.out, title=args.title))


if __name__ == "__main__":
    main()
