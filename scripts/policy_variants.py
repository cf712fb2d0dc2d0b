"""Variants of ``best`` on the same crowds: the table of docs/results/simulation.md ("Why `best` loses
1-3 % in the assembly at 0.15, and variants tried"). Each variant changes one thing in a
``best`` policy object before it runs; ``nearest`` (``nearest-informed`` for the blocked exits) is the
baseline, and the script prints each variant's mean change against it (mean difference over the
baseline's mean) over the crowds of seeds
``SEED .. SEED + TRIALS - 1``.

    python scripts/policy_variants.py ../shared/floorplans/paper_school/map.yaml assembly 0.15 \\
        --trials 6 --variants best,shortest-first,borders,flow-1.5     # repository root
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Callable

import numpy as np

from evac import floorplan
from evac.routing import paths as route_paths
from evac.routing.gait import SPECIFIC_FLOW
from evac.routing.grid import build_graph
from evac.routing.network import STEP_S, build_network
from evac.routing.policy import Advice, LiveState, Reserve, keep_open, make_policy
from evac.sim import jps
from evac.sim.crowd import CrowdSim
from evac.sim.experiment import trial_starts
from evac.sim.scenario import load_scenario
from evac.sim.spawn import agents_for_density


def shortest_way_first(policy: Reserve) -> None:
    """Advise the shortest way until the meter has measured an exit, CCRP from then on."""
    plan = policy.plan

    def first_measure(state: LiveState) -> Advice:
        advice = plan(state)
        meter = policy.meter
        if np.isfinite(meter.capacity_ps).any() or (meter.at_least_ps > 0).any():
            return advice
        nodes = policy.graph.node_at(state.xy)
        keep = keep_open(state.current, advice.fields, nodes)
        exits = np.where(keep, state.current if state.current is not None else -1, advice.fields.best_exit(nodes))
        straight = [()] * len(exits)
        return Advice(exits=exits, fields=advice.fields, paths=straight, gates=straight)

    policy.plan = first_measure


def one_way_per_region(policy: Reserve) -> None:
    """Send everyone of a region to the exit the plan gives most of them (no split streams at a door)."""
    plan = policy.plan

    def unsplit(state: LiveState) -> Advice:
        advice = plan(state)
        region = policy.network.region_of(state.xy)
        exits = advice.exits.copy()
        for r in np.unique(region[region >= 0]):
            members = np.flatnonzero(region == r)
            exits[members] = np.bincount(exits[members]).argmax()
        moved = exits != advice.exits
        paths = [() if moved[i] else p for i, p in enumerate(advice.paths)] if advice.paths is not None else None
        gates = [() if moved[i] else g for i, g in enumerate(advice.gates)] if advice.gates is not None else None
        return Advice(exits=exits, fields=advice.fields, paths=paths, gates=gates)

    policy.plan = unsplit


def unguarded(policy: Reserve) -> None:
    """Send people past busy doors as the plan says (``best`` before :data:`evac.routing.paths.BUSY_DOOR_S`)."""
    route_paths.BUSY_DOOR_S = np.inf


def exits_only(policy: Reserve) -> None:
    """Hand out CCRP's exit split only, everyone walking the shortest way to their exit (``reserve``)."""
    policy.by_path = False


def waypoint_reach(least_m: float, most_m: float) -> Callable[[Reserve], None]:
    """JuPedSim counts a gate's waypoint reached within ``least_m``-``most_m`` (half the gate's width)."""
    def apply(policy: Reserve) -> None:
        jps.WAYPOINT_REACH_M = (least_m, most_m)
    return apply


def scaled(links: float = 1.0, exits: float = 1.0) -> Callable[[Reserve], None]:
    """Plan with the links' and the exits' capacities multiplied."""
    def apply(policy: Reserve) -> None:
        net = policy.network
        policy.network = replace(net, capacity=net.capacity * links, exit_capacity=net.exit_capacity * exits)
    return apply


def borders(policy: Reserve) -> None:
    """Plan with the links' border lengths as their widths (``best`` before it counted openings)."""
    net = policy.network
    policy.network = replace(net, width_m=net.border_m, capacity=SPECIFIC_FLOW * net.border_m * STEP_S)


def no_meter(policy: Reserve) -> None:
    """Plan with the model's exit capacities throughout."""
    policy.meter.capacities = lambda model_ps: np.asarray(model_ps, dtype=float)


def replan_every(seconds: float) -> Callable[[Reserve], None]:
    """Re-plan every ``seconds`` instead of :data:`evac.routing.policy.REPLAN_EVERY_S`."""
    def apply(policy: Reserve) -> None:
        policy.replan_every_s = seconds
    return apply


def plan_once(policy: Reserve) -> None:
    """Plan at t = 0 only."""
    policy.replan_every_s = None


VARIANTS: dict[str, Callable[[Reserve], None]] = {
    "best": lambda policy: None,
    "shortest-first": shortest_way_first,
    "borders": borders,
    "one-way": one_way_per_region,
    "doors-0.6": scaled(links=0.6),
    "exits-1.5": scaled(exits=1.5 / SPECIFIC_FLOW),
    "flow-1.5": scaled(links=1.5 / SPECIFIC_FLOW, exits=1.5 / SPECIFIC_FLOW),
    "no-meter": no_meter,
    "plan-once": plan_once,
    "replan-5": replan_every(5.0),
    "replan-10": replan_every(10.0),
    "exits-only": exits_only,
    "reach-1-3": waypoint_reach(1.0, 3.0),
    "unguarded": unguarded,
}
"""What each variant changes in a ``best`` policy (or in the module settings it runs with)."""
SETTINGS = {(route_paths, "BUSY_DOOR_S"): route_paths.BUSY_DOOR_S, (jps, "WAYPOINT_REACH_M"): jps.WAYPOINT_REACH_M}
"""The module settings variants change, and their values, restored before every run."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("floorplan"); parser.add_argument("scenario"); parser.add_argument("density", type=float)
    parser.add_argument("--trials", type=int, default=6); parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engine", choices=("own", "jupedsim"), default="own")
    parser.add_argument("--variants", default="best,shortest-first",
                        help=f"comma-separated, each one of {', '.join(VARIANTS)} or several joined by '+'")
    args = parser.parse_args()
    plan = floorplan.load(args.floorplan)
    graph, net = build_graph(plan), build_network(plan)
    sim, scenario = CrowdSim(graph), load_scenario(args.scenario)
    baseline = "nearest-informed" if args.scenario.startswith("blocked") else "nearest"
    names = [baseline, *args.variants.split(",")]
    egress: dict[str, list[float]] = {name: [] for name in names}
    for starts in trial_starts(plan, agents_for_density(plan, args.density), args.seed, args.trials, scenario):
        book = scenario.hazard_book(graph, starts)
        for name in names:
            for (module, setting), value in SETTINGS.items():
                setattr(module, setting, value)
            policy = make_policy(baseline if name == baseline else "best", graph, network=net)
            for part in name.split("+") if name != baseline else ():
                VARIANTS[part](policy)
            if args.engine == "own":
                record = sim.run(starts, policy, hazards=book)
            else:
                record = jps.run_jupedsim(plan, starts, policy, crowd=sim.config, hazards=book)
            egress[name].append(min(record.egress_s, sim.config.max_time_s))
    base = np.array(egress[baseline])
    for name in names:
        diff = np.array(egress[name]) - base
        print(f"{plan.name} {args.scenario} {args.density} {args.engine} {name:16s} mean {np.mean(egress[name]):7.1f} s "
              f"{100 * diff.mean() / base.mean():+6.1f} % (per crowd {np.round(100 * diff / base, 1).tolist()})")


if __name__ == "__main__":
    main()
