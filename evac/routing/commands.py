"""``evac route`` and ``evac bench routing``."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from evac.core.arguments import subcommand_group
from evac.core.errors import EvacError
from evac.floorplan.io import load
from evac.routing.bench import Clock, markdown_table, run_benchmark
from evac.routing.grid import build_graph
from evac.routing.planners import Algorithm, Planner
from evac.routing.plot import plot_benchmark
from evac.routing.route import route_crowd


class AgentsFileError(EvacError):
    """An agents CSV that cannot be read."""


class BenchArgumentError(EvacError):
    """A benchmark option that does not make sense."""


def read_agents(path: str | Path) -> np.ndarray:
    """Agent positions (N, 2) from a CSV with a header naming columns ``x`` and ``y`` (world metres).

    Raises:
        AgentsFileError: missing file, missing columns, or a value that is not a number.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise AgentsFileError(f"cannot read agents file {path}: {getattr(err, 'strerror', None) or err}") from None
    reader = csv.reader(text.splitlines())
    header = [h.strip().lower() for h in next(reader, [])]
    if "x" not in header or "y" not in header:
        raise AgentsFileError(f"{path}: the header must name columns 'x' and 'y' (got {','.join(header) or 'nothing'})")
    ix, iy = header.index("x"), header.index("y")
    rows = []
    for line, row in enumerate(reader, start=2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            rows.append((float(row[ix]), float(row[iy])))
        except (IndexError, ValueError):
            raise AgentsFileError(f"{path}, line {line}: expected numbers in columns x and y, got {row}") from None
    return np.array(rows, dtype=float).reshape(-1, 2)


def unit_interval(text: str) -> float:
    """argparse type: a number in [0, 1] for beta."""
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a number >= 0 (the density gain)."""
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: one integer >= 1."""
    values = int_list(text)
    if len(values) != 1:
        raise argparse.ArgumentTypeError(f"expected one positive integer, got {text!r}")
    return values[0]


def int_list(text: str) -> list[int]:
    """argparse type: comma-separated positive integers."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def algorithm_list(text: str) -> list[Algorithm]:
    """argparse type: comma-separated algorithm names."""
    names = [v.strip() for v in text.split(",") if v.strip()]
    known = [a.value for a in Algorithm]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown algorithm(s) {unknown or text!r}; choose from {','.join(known)}")
    return [Algorithm(n) for n in names]


def run_route(args: argparse.Namespace) -> int:
    """``evac route``: route every agent of a CSV and write the routes JSON."""
    plan = load(args.floorplan)
    xy = read_agents(args.agents)
    crowd = route_crowd(Planner(build_graph(plan)), xy, algorithm=args.algorithm, beta=args.beta,
                        gamma=args.gamma, use_density=not args.no_density)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(crowd.to_json()))
    failed = len(crowd.outcomes) - len(crowd.routes)
    print(f"routed {len(crowd.routes)} of {len(xy)} agents ({failed} with errors) -> {out}", file=sys.stderr)
    return 0


def run_bench(args: argparse.Namespace) -> int:
    """``evac bench routing``: time every planner and write the results JSON (and plot)."""
    clock = Clock(args.clock)
    if clock is Clock.CPU and max(args.workers) > 1:
        raise BenchArgumentError("--clock cpu counts only this process's time: use it with --workers 1")
    plan = load(args.floorplan)
    densities = {"both": (True, False), "on": (True,), "off": (False,)}[args.density]
    results = run_benchmark(plan, agents=args.agents, workers=args.workers, repeats=args.repeats,
                            algorithms=args.algorithms, densities=densities, clock=clock)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"floorplan": plan.name, "results": [r.to_json() for r in results]}, indent=1))
    print(f"median ms per update ({clock.value} clock) on '{plan.name}':\n" + markdown_table(results))
    if args.plot:
        plot_benchmark(results, args.plot,
                       title=f"routing on '{plan.name}' ({plan.free.sum()} free cells, {clock.value} clock)")
        print(f"plot: {args.plot}")
    print(f"results: {out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac route`` and ``evac bench routing``."""
    route = subparsers.add_parser(
        "route", help="congestion-aware routes for agents on a floorplan",
        description="Route every agent of AGENTS_CSV (header with columns x,y in world metres) to "
        "its most time-efficient exit. The density map is built from the agents themselves.")
    route.add_argument("floorplan", metavar="FLOORPLAN_YAML")
    route.add_argument("--agents", required=True, metavar="AGENTS_CSV", help="CSV with header x,y (metres)")
    route.add_argument("--algorithm", choices=[a.value for a in Algorithm], default="field",
                       help="planner (all are exactly optimal; default: field)")
    route.add_argument("--beta", type=unit_interval, default=0.5,
                       help="weight of distance against density in the step cost (default 0.5)")
    route.add_argument("--gamma", type=non_negative_float, default=5.0, help="density gain (default 5)")
    route.add_argument("--no-density", action="store_true", help="route by distance only")
    route.add_argument("--out", required=True, metavar="ROUTES_JSON", help="where to write the routes")
    route.set_defaults(func=run_route)

    bench = subcommand_group(subparsers, "bench", help="benchmarks")
    routing = bench.add_parser(
        "routing", help="run time vs agents for every planner (the paper's Fig. 9)",
        description="Times one density update (density map + every agent's route) for Dijkstra, "
        "A* per exit, multi-destination A* and the cost-to-go field, with 1..K worker processes.")
    routing.add_argument("floorplan", metavar="FLOORPLAN_YAML")
    routing.add_argument("--agents", type=int_list, default=[50, 100, 200, 500, 1000],
                         help="comma-separated crowd sizes (default 50,100,200,500,1000)")
    routing.add_argument("--workers", type=int_list, default=[1, 2],
                         help="comma-separated worker counts; 1 = in-process (default 1,2)")
    routing.add_argument("--repeats", type=positive_int, default=5, help="timed runs per configuration (default 5)")
    routing.add_argument("--algorithms", type=algorithm_list, default=list(Algorithm),
                         help="comma-separated subset of " + ",".join(a.value for a in Algorithm))
    routing.add_argument("--density", choices=["both", "on", "off"], default="both",
                         help="time with the density map, without, or both (default)")
    routing.add_argument("--clock", choices=[c.value for c in Clock], default="wall",
                         help="wall time (default) or this process's CPU time (with --workers 1)")
    routing.add_argument("--json", required=True, metavar="OUT_JSON", help="results file")
    routing.add_argument("--plot", metavar="OUT_PNG", help="log-scale chart like the paper's Fig. 9")
    routing.set_defaults(func=run_bench)
