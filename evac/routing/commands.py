"""``evac route``, ``evac bench routing`` and ``evac bench advice``."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from evac.core.arguments import (add_allow_leaks_argument, add_floorplan_argument, add_json_switch, add_plot_argument,
                                 add_quiet_argument, add_report_argument, add_step_cost_arguments, int_list, positive_int,
                                 subcommand_group, write_json)
from evac.core.errors import EvacError
from evac.density.kernel import GAMMA
from evac.floorplan.check import refuse_leaks
from evac.floorplan.io import load
from evac.routing.bench import Clock, markdown_table, run_benchmark, time_replans
from evac.routing.grid import BETA
from evac.routing.planners import Algorithm, Planner
from evac.routing.growth import growth_table, run_growth
from evac.routing.plot import plot_benchmark, plot_growth
from evac.routing.resolution import people_grid
from evac.routing.route import route_crowd


class AgentsFileError(EvacError):
    """An agents CSV that cannot be read."""


class BenchArgumentError(EvacError):
    """A benchmark option that does not make sense."""


class RouteArgumentError(EvacError):
    """``evac route`` options that do not make sense together."""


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


def resolution_list(text: str) -> list[float]:
    """argparse type: comma-separated cell sizes in metres, each in [0.02, 2]."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or not all(0.02 <= v <= 2.0 for v in values):
        raise argparse.ArgumentTypeError(f"cell sizes must lie in [0.02, 2] m, got {text!r}")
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
    """``evac route``: route every agent of a CSV; the routes JSON to ``--out`` and/or stdout (``--json``)."""
    if args.out is None and not args.json:
        raise RouteArgumentError("say where the routes go: --out ROUTES.json, --json (stdout), or both")
    plan = load(args.floorplan)
    if not args.allow_leaks:
        refuse_leaks(plan)
    xy = read_agents(args.agents)
    people = people_grid(plan)
    crowd = route_crowd(Planner(people.graph), xy, algorithm=args.algorithm, beta=args.beta,
                        gamma=args.gamma, use_density=not args.no_density, people=people)
    routes = crowd.to_json()
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(routes))
    if args.json:
        print(json.dumps(routes))
    failed = len(crowd.outcomes) - len(crowd.routes)
    print(f"routed {len(crowd.routes)} of {len(xy)} agents ({failed} with errors)"
          + (f" -> {args.out}" if args.out is not None else ""), file=sys.stderr)
    return 0


def run_bench(args: argparse.Namespace) -> int:
    """``evac bench routing``: time every planner; the table (or ``--json``), the ``--report`` file and ``--plot``."""
    if args.resolutions is not None:
        return run_growth_bench(args)
    if args.floorplan is None:
        raise BenchArgumentError("give --floorplan FILE.yaml, or --resolutions to measure growth on the school")
    clock = Clock(args.clock)
    if clock is Clock.CPU and max(args.workers) > 1:
        raise BenchArgumentError("--clock cpu counts only this process's time: use it with --workers 1")
    plan = load(args.floorplan)
    densities = {"both": (True, False), "on": (True,), "off": (False,)}[args.density]
    results = run_benchmark(plan, agents=args.agents, workers=args.workers, repeats=args.repeats,
                            algorithms=args.algorithms, densities=densities, clock=clock, progress=not args.quiet)
    report = {"floorplan": plan.name, "clock": clock.value, "results": [r.to_json() for r in results]}
    if args.report is not None:
        write_json(args.report, report)
    if args.plot:
        plot_benchmark(results, args.plot,
                       title=f"routing on '{plan.name}' ({plan.free.sum()} free cells, {clock.value} clock)")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"median ms per update ({clock.value} clock) on '{plan.name}':\n" + markdown_table(results))
    if args.plot:
        print(f"plot: {args.plot}")
    if args.report is not None:
        print(f"results: {args.report}")
    return 0


def run_bench_advice(args: argparse.Namespace) -> int:
    """``evac bench advice``: CPU time of one re-plan per policy and crowd size."""
    from evac.routing.policy import resolve

    for name in args.policies:
        resolve(name)
    plan = load(args.floorplan)
    results = time_replans(plan, policies=args.policies, agents=args.agents, repeats=args.repeats)
    report = {"floorplan": plan.name, "clock": Clock.CPU.value, "results": [r.to_json() for r in results]}
    if args.report is not None:
        write_json(args.report, report)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    lines = ["| policy | agents | median ms | max ms | exits changed |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {r.policy} | {r.agents} | {1000 * r.seconds_median:.1f} | {1000 * r.seconds_max:.1f} | {r.changed} |"
              for r in results]
    print(f"re-plan CPU time on '{plan.name}' (one core):\n" + "\n".join(lines))
    return 0


def run_growth_bench(args: argparse.Namespace) -> int:
    """``evac bench routing --resolutions``: growth with the map's cells; the table, ``--report`` and ``--plot``."""
    if args.floorplan is not None:
        raise BenchArgumentError("--resolutions redraws the bundled school: leave out --floorplan")
    clock = Clock(args.clock)
    points = run_growth(args.resolutions, args.agents, repeats=args.repeats, clock=clock)
    report = {"floorplan": "school", "clock": clock.value, "results": [p.to_json() for p in points]}
    if args.report is not None:
        write_json(args.report, report)
    if args.plot:
        plot_growth(points, args.plot)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"growth on the bundled school redrawn at each resolution (median {clock.value} ms, one core; "
          "start-up on the wall clock):\n"
          + growth_table(points))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evac route``, ``evac bench routing`` and ``evac bench advice``."""
    route = subparsers.add_parser(
        "route", help="congestion-aware routes for agents on a floorplan",
        description="Route every agent of AGENTS.csv (header with columns x,y in world metres) to "
        "its most time-efficient exit. The density map is built from the agents themselves. The routes "
        "(JSON) go to --out and/or stdout (--json); a one-line summary goes to stderr.")
    add_floorplan_argument(route, positional_alias=True)
    add_allow_leaks_argument(route)
    route.add_argument("--agents", required=True, type=Path, metavar="AGENTS.csv",
                       help="CSV with header x,y (metres)")
    route.add_argument("--algorithm", choices=[a.value for a in Algorithm], default="field",
                       help="planner (all are exactly optimal)")
    add_step_cost_arguments(route, beta=BETA, gamma=GAMMA)
    route.add_argument("--no-density", action="store_true", help="route by distance only")
    route.add_argument("--out", type=Path, metavar="ROUTES.json", help="write the routes here")
    add_json_switch(route, help="print the routes as JSON on stdout")
    route.set_defaults(func=run_route)

    bench = subcommand_group(subparsers, "bench", help="benchmarks")
    routing = bench.add_parser(
        "routing", help="run time vs agents for every planner (the paper's Fig. 9)",
        description="Times one density update (density map + every agent's route) for Dijkstra, "
        "A* per exit, multi-destination A* and the cost-to-go field, with 1..K worker processes. "
        "Prints a Markdown table of median milliseconds (or, with --json, every result as JSON). Maps finer "
        "than 0.25 m are planned on their people-sized grid (<= 0.5 m cells). With --resolutions it "
        "measures growth with the map's cells instead.")
    add_floorplan_argument(routing, positional_alias=True, required=False)
    routing.add_argument("--resolutions", type=resolution_list, default=None, metavar="M,M,...",
                         help="instead of --floorplan: redraw the bundled school at these cell sizes (metres; "
                         "e.g. 1,0.3125,0.1,0.05 = 10^4 to 4x10^6 cells) and measure the field's update by stage, "
                         "start-up and peak memory, each floor in a fresh process (default: off)")
    routing.add_argument("--agents", type=int_list, default=[50, 100, 200, 500, 1000], metavar="N,N,...",
                         help="comma-separated crowd sizes")
    routing.add_argument("--workers", type=int_list, default=[1, 2], metavar="K,K,...",
                         help="comma-separated worker counts; 1 = in-process")
    routing.add_argument("--repeats", type=positive_int, default=5, help="timed runs per configuration")
    routing.add_argument("--algorithms", type=algorithm_list, default=list(Algorithm), metavar="NAME,...",
                         help="comma-separated subset of " + ",".join(a.value for a in Algorithm))
    routing.add_argument("--density", choices=["both", "on", "off"], default="both",
                         help="time with the density map, without, or both")
    routing.add_argument("--clock", choices=[c.value for c in Clock], default="wall",
                         help="wall time, or this process's CPU time (with --workers 1)")
    add_report_argument(routing, help="write every result as JSON to this file")
    add_json_switch(routing, help="print every result as JSON on stdout instead of the table", path_alias=True)
    add_plot_argument(routing, help="log-scale chart like the paper's Fig. 9")
    add_quiet_argument(routing)
    routing.set_defaults(func=run_bench)

    advice = bench.add_parser(
        "advice", help="CPU time of an advice policy's re-plan (what evac serve does every --replan-hz)",
        description="Times one re-plan of every person's exit (with everyone's current exit, as the server "
        "re-plans) per policy and crowd size, on this process's CPU time (one core). Prints a Markdown table "
        "(or, with --json, every result as JSON).")
    add_floorplan_argument(advice, positional_alias=True)
    advice.add_argument("--policies", type=lambda t: [v.strip() for v in t.split(",") if v.strip()],
                        default=["best", "nearest", "paper"], metavar="NAME,...",
                        help="comma-separated policies (default: best,nearest,paper)")
    advice.add_argument("--agents", type=int_list, default=[500, 1000, 2000], metavar="N,N,...",
                        help="comma-separated crowd sizes (default: 500,1000,2000)")
    advice.add_argument("--repeats", type=positive_int, default=5, help="timed re-plans per configuration")
    add_report_argument(advice, help="write every result as JSON to this file")
    add_json_switch(advice, help="print every result as JSON on stdout instead of the table")
    advice.set_defaults(func=run_bench_advice)
