"""``evac simulate``: egress experiments in our simulator or JuPedSim, one point or a density sweep."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from evac import floorplan
from evac.core.arguments import add_floorplan_argument, add_json_switch, add_quiet_argument, print_result, random_seed
from evac.core.errors import EvacError
from evac.routing.grid import build_graph
from evac.sim.experiment import (Engine, Experiment, lower_bound_s, paired, remaining_curve, run_experiment,
                                 trial_starts)
from evac.routing.network import build_network
from evac.routing.policy import PolicyName, resolve
from evac.sim.plots import plot_remaining, plot_sweep
from evac.sim.scenario import ScenarioName, load_scenario
from evac.sim.spawn import agents_for_density


class SimulateError(EvacError):
    """Bad arguments to ``evac simulate``."""


def register(subparsers) -> None:
    """Add the ``simulate`` subcommand."""
    names = "|".join(s.value for s in PolicyName)
    parser = subparsers.add_parser(
        "simulate", help="simulate an evacuation (own simulator or JuPedSim), one point or a density sweep",
        description="Simulate evacuations of the floorplan. One point: writes DIR/summary.json, "
        "DIR/remaining.csv, DIR/remaining.png, DIR/details.json. With --sweep D1,D2,...: every strategy "
        "(comma list) and engine (comma list) at every density, writing DIR/sweep.csv, DIR/sweep.json, "
        "egress_vs_density_<engine>.png, remaining_d<D>_<engine>.png and one point's files per "
        "DIR/<engine>/d<D>/<strategy>/; sweep.json compares every point trial by trial with the first "
        "strategy of the list (paired t-test). 'best' is the recommended strategy. Prints a summary "
        "(--json: the point's summary and details, or the sweep's records, as JSON).")
    add_floorplan_argument(parser, positional_alias=True)
    parser.add_argument("--strategy", default="best", metavar="NAME[,NAME...]",
                        help=f"{names} (comma list with --sweep)")
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--agents", type=int, help="people per trial (default: from --density)")
    size.add_argument("--density", type=float, help="people per m^2 of free floor (default: 0.04)")
    parser.add_argument("--sweep", metavar="D1,D2,...",
                        help="comma list of densities (people/m^2), e.g. 0.02,0.03,0.04,0.05,0.06")
    parser.add_argument("--scenario", default="uniform", metavar="NAME|FILE.yaml",
                        help=f"{'|'.join(s.value for s in ScenarioName)}, or a YAML file with crowd shares per "
                        "rectangle and hazards with start times (see evac.sim.scenario; default: uniform)")
    parser.add_argument("--trials", type=int, default=20, help="trials per point")
    parser.add_argument("--seed", type=random_seed, default=0, help="base seed; trial k uses seed + k")
    parser.add_argument("--engine", default="own", metavar="own|jupedsim", help="simulator (comma list with --sweep)")
    parser.add_argument("--server", metavar="URL",
                        help="closed loop: every simulated person is a WebSocket pose client of the evac server at "
                        "URL and walks to the exit it sends, in real time (own engine, one trial of the crowd of "
                        "--seed); compared with the in-process run of --strategy on the same crowd")
    parser.add_argument("--keys", type=Path, default=None, metavar="KEYS.json",
                        help="with --server: the server's keys.json (enrolment key for the simulated people, "
                        "operator key to read its state)")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    add_json_switch(parser, help="print the result as JSON on stdout")
    add_quiet_argument(parser)
    parser.set_defaults(func=simulate)


def _split(text: str, kind: str, allow_many: bool) -> list[str]:
    """Comma list of names, checked for count."""
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items or (len(items) > 1 and not allow_many):
        raise SimulateError(f"give one {kind} (a comma list only with --sweep), got {text!r}")
    return items


def _engines(text: str, allow_many: bool) -> list[Engine]:
    """Parse ``--engine``."""
    try:
        return [Engine(e) for e in _split(text, "engine", allow_many)]
    except ValueError:
        raise SimulateError(f"unknown engine in {text!r}; choose own or jupedsim") from None


def _densities(text: str) -> list[float]:
    """Parse ``--sweep``."""
    try:
        return [float(d) for d in _split(text, "density", True)]
    except ValueError:
        raise SimulateError(f"--sweep takes comma-separated numbers, got {text!r}") from None


def _write_point(result: Experiment, out: Path) -> dict:
    """One point's summary.json, details.json, remaining.csv and remaining.png; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    bound = float(np.mean(result.lower_bound_s))
    walk = float(np.mean(result.free_walk_s))
    details = {"lower_bound_s": result.lower_bound_s, "mean_lower_bound_s": round(bound, 2),
               "ratio_to_bound": round(summary["mean_egress_s"] / bound, 3),
               "free_walk_s": result.free_walk_s, "mean_free_walk_s": round(walk, 2),
               "ratio_to_free_walk": round(summary["mean_egress_s"] / walk, 3),
               "not_evacuated": int(sum(np.isinf(t).sum() for t in result.exit_times))}
    (out / "details.json").write_text(json.dumps(details, indent=2) + "\n")
    curve = remaining_curve(result.exit_times)
    np.savetxt(out / "remaining.csv", curve, delimiter=",", fmt="%.3f",
               header="time_s,mean_remaining,band_lo,band_hi", comments="")
    plot_remaining({result.strategy: curve}, out / "remaining.png",
                   title=f"{Path(result.floorplan).parent.name or result.floorplan}: {result.agents} people, "
                   f"{result.trials} trials ({result.engine})")
    return summary | details


def simulate(args: argparse.Namespace) -> int:
    """Run the experiment the arguments describe."""
    if args.trials < 1:
        raise SimulateError(f"--trials must be >= 1, got {args.trials}")
    plan = floorplan.load(args.floorplan)
    args.scenario = load_scenario(args.scenario)
    sweep = args.sweep is not None
    strategies = _split(args.strategy, "strategy", sweep)
    engines = _engines(args.engine, sweep)
    graph = build_graph(plan)
    for name in strategies:
        resolve(name)
    network = build_network(plan)
    if args.server is not None:
        return _closed_loop(graph, network, strategies[0], engines[0], args)
    if not sweep:
        agents = args.agents if args.agents is not None else agents_for_density(plan, args.density or 0.04)
        bounds = _bounds(graph, network, agents, args)
        result = run_experiment(graph, network, strategies[0], engine=engines[0], agents=agents,
                                trials=args.trials, seed=args.seed, bounds=bounds, scenario=args.scenario,
                                progress=not args.quiet)
        point = _write_point(result, args.out)
        print_result(point, as_json=args.json,
                     text=f"{point['strategy']} ({point['engine']}): {point['agents']} people, {point['trials']} "
                     f"trials, mean egress {point['mean_egress_s']} s (98 % CI {point['ci98_s'][0]} to "
                     f"{point['ci98_s'][1]} s), {point['ratio_to_bound']} x the quickest-flow bound, "
                     f"{point['ratio_to_free_walk']} x the free walk; files in {args.out}")
        return 0
    _run_sweep(plan, graph, network, strategies, engines, _densities(args.sweep), args)
    return 0


def _closed_loop(graph, network, strategy: str, engine: Engine, args: argparse.Namespace) -> int:
    """``--server``: one crowd through the server and in-process; DIR/closed_loop.json."""
    from evac.routing.policy import make_policy
    from evac.sim.crowd import CrowdSim
    from evac.core.keys import read_keys
    from evac.sim.served import run_served, server_policy

    if args.sweep is not None or engine is not Engine.OWN or args.trials != 1:
        raise SimulateError("--server runs one trial (--trials 1) of one point in the own engine, without --sweep")
    keys = read_keys(args.keys) if args.keys is not None else None
    served = server_policy(args.server, keys)
    if resolve(served) is not resolve(strategy):
        raise SimulateError(f"the server at {args.server} serves {served!r}, not {strategy!r}: "
                            f"start it with --policy {strategy} or pass --strategy {served}")
    agents = args.agents if args.agents is not None else agents_for_density(graph.plan, args.density or 0.04)
    starts = trial_starts(graph.plan, agents, args.seed, 1, args.scenario)[0]
    sim = CrowdSim(graph)
    looped, changes, behind_s = run_served(sim, starts, make_policy(strategy, graph, network=network),
                                           url=args.server, keys=keys)
    alone = sim.run(starts, make_policy(strategy, graph, network=network))
    result = {"floorplan": str(graph.plan.source or graph.plan.name), "strategy": strategy, "agents": agents,
              "seed": args.seed, "served_egress_s": round(looped.egress_s, 2),
              "in_process_egress_s": round(alone.egress_s, 2),
              "difference_pct": round(100 * (looped.egress_s - alone.egress_s) / alone.egress_s, 2),
              "not_evacuated": int(np.isinf(looped.exit_time_s).sum()), "behind_real_time_s": round(behind_s, 3),
              "route_changes": {"median": float(np.median(changes)), "p95": float(np.percentile(changes, 95)),
                                "max": int(changes.max()), "total": int(changes.sum())}}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "closed_loop.json").write_text(json.dumps(result, indent=2) + "\n")
    print_result(result, as_json=args.json,
                 text=f"served {result['served_egress_s']} s, in-process {result['in_process_egress_s']} s "
                 f"({result['difference_pct']:+} %), route changes per person median {result['route_changes']['median']}"
                 f" p95 {result['route_changes']['p95']}, at most {behind_s:.2f} s behind real time;"
                 f" {args.out / 'closed_loop.json'}")
    return 0


def _bounds(graph, network, agents: int, args: argparse.Namespace) -> list[float]:
    """Quickest-flow lower bound of every trial's crowd."""
    crowds = trial_starts(graph.plan, agents, args.seed, args.trials, args.scenario)
    return [lower_bound_s(network, graph, s, args.scenario.hazard_book(graph, s)) for s in crowds]


def _run_sweep(plan, graph, network, strategies: list[str], engines: list[Engine], densities: list[float],
               args: argparse.Namespace) -> None:
    """Every strategy x engine x density; the sweep files and plots."""
    args.out.mkdir(parents=True, exist_ok=True)
    rows, points = [], []
    for density in densities:
        agents = agents_for_density(plan, density)
        bounds = _bounds(graph, network, agents, args)
        for engine in engines:
            curves, done = {}, {}
            for name in strategies:
                result = done[name] = run_experiment(graph, network, name, engine=engine, agents=agents,
                                                     trials=args.trials, seed=args.seed, bounds=bounds,
                                                     scenario=args.scenario, progress=not args.quiet)
                point = _write_point(result, args.out / engine.value / f"d{density:g}" / name)
                baseline = done.get(strategies[0])
                points.append({"density": density, **point, "baseline": strategies[0],
                               **paired(result, baseline).record()})
                curves[name] = remaining_curve(result.exit_times)
                rows += [[density, agents, args.scenario.name, name, engine.value, k, e, b, w]
                         for k, (e, b, w) in enumerate(zip(result.egress_s, bounds, result.free_walk_s))]
                _save_sweep(args.out, rows, points)
            plot_remaining(curves, args.out / f"remaining_d{density:g}_{engine.value}.png",
                           title=f"{plan.name}: {agents} people ({density:g}/m$^2$), {args.trials} trials, "
                           f"{engine.value}")
    for engine in engines:
        series = {name: [(p["density"], p["mean_egress_s"], *p["ci98_s"]) for p in points
                         if p["strategy"] == name and p["engine"] == engine.value] for name in strategies}
        plot_sweep(series, args.out / f"egress_vs_density_{engine.value}.png",
                   title=f"{plan.name}: egress time vs density ({engine.value}, {args.trials} trials/point)")
    records = [{k: p[k] for k in ("density", "scenario", "strategy", "engine", "agents", "mean_egress_s", "ci98_s",
                                  "ratio_to_bound", "ratio_to_free_walk", "vs_baseline_pct", "paired_p")}
               for p in points]
    print_result(records, as_json=args.json)


def _save_sweep(out: Path, rows: list[list], points: list[dict]) -> None:
    """Write sweep.csv (one row per trial) and sweep.json (one record per point) so far."""
    with open(out / "sweep.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["density", "agents", "scenario", "strategy", "engine", "trial", "egress_s", "lower_bound_s",
                         "free_walk_s"])
        writer.writerows(rows)
    (out / "sweep.json").write_text(json.dumps(points, indent=1) + "\n")

