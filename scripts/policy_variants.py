"""Variants of ``best`` on the same crowds: the table of docs/results/simulation.md ("Why `best` loses
1-3 % in the assembly at 0.15, and variants tried"). Each variant changes one thing in a
``best`` policy object before it runs; ``nearest`` (``nearest-informed`` for the blocked exits) is the
baseline, and the script prints each variant's mean change against it (mean difference over the
baseline's mean) over the crowds of seeds
``SEED .. SEED + TRIALS - 1``.

    python scripts/policy_variants.py ../shared/floorplans/paper_school/map.yaml assembly 0.15 \\
        --trials 6 --variants best,shortest-first,openings,flow-1.5     # repository root
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Callable

import numpy as np

from evac import floorplan
from evac.routing.gait import SPECIFIC_FLOW
from evac.routing.grid import build_graph
from evac.routing.network import STEP_S, FloorNetwork, build_network
from evac.routing.policy import Advice, LiveState, Reserve, keep_open, make_policy
from evac.sim.crowd import CrowdSim
from evac.sim.experiment import trial_starts
from evac.sim.scenario import load_scenario
from evac.sim.spawn import agents_for_density


def opening_widths_m(net: FloorNetwork) -> np.ndarray:
    """(L,) each link's width as the cell count of the narrower side of its border (the border's cell
    adjacencies count a staircase border across a 2-cell door as 3)."""
    labels, half = net.labels, len(net.src) // 2
    widths = np.empty(half)
    for link in range(half):
        a, b = net.src[link], net.dst[link]
        near, far = set(), set()
        for dr, dc in ((0, 1), (1, 0)):
            first, second = labels[:labels.shape[0] - dr, :labels.shape[1] - dc], labels[dr:, dc:]
            for r, c in np.argwhere((first == a) & (second == b)):
                near.add((r, c)); far.add((r + dr, c + dc))
            for r, c in np.argwhere((first == b) & (second == a)):
                far.add((r, c)); near.add((r + dr, c + dc))
        widths[link] = min(len(near), len(far)) * net.plan.resolution
    return np.concatenate([widths, widths])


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


def scaled(links: float = 1.0, exits: float = 1.0) -> Callable[[Reserve], None]:
    """Plan with the links' and the exits' capacities multiplied."""
    def apply(policy: Reserve) -> None:
        net = policy.network
        policy.network = replace(net, capacity=net.capacity * links, exit_capacity=net.exit_capacity * exits)
    return apply


def openings(policy: Reserve) -> None:
    """Plan with :func:`opening_widths_m` as the links' widths."""
    width = opening_widths_m(policy.network)
    policy.network = replace(policy.network, width_m=width, capacity=SPECIFIC_FLOW * width * STEP_S)


def no_meter(policy: Reserve) -> None:
    """Plan with the model's exit capacities throughout."""
    policy.meter.capacities = lambda model_ps: np.asarray(model_ps, dtype=float)


def plan_once(policy: Reserve) -> None:
    """Plan at t = 0 only."""
    policy.replan_every_s = None


VARIANTS: dict[str, Callable[[Reserve], None]] = {
    "best": lambda policy: None,
    "shortest-first": shortest_way_first,
    "openings": openings,
    "one-way": one_way_per_region,
    "doors-0.6": scaled(links=0.6),
    "exits-1.5": scaled(exits=1.5 / SPECIFIC_FLOW),
    "flow-1.5": scaled(links=1.5 / SPECIFIC_FLOW, exits=1.5 / SPECIFIC_FLOW),
    "no-meter": no_meter,
    "plan-once": plan_once,
}
"""What each variant changes in a ``best`` policy."""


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
            policy = make_policy(baseline if name == baseline else "best", graph, network=net)
            for part in name.split("+") if name != baseline else ():
                VARIANTS[part](policy)
            if args.engine == "own":
                record = sim.run(starts, policy, hazards=book)
            else:
                from evac.sim.jps import run_jupedsim
                record = run_jupedsim(plan, starts, policy, crowd=sim.config, hazards=book)
            egress[name].append(min(record.egress_s, sim.config.max_time_s))
    base = np.array(egress[baseline])
    for name in names:
        diff = np.array(egress[name]) - base
        print(f"{plan.name} {args.scenario} {args.density} {args.engine} {name:16s} mean {np.mean(egress[name]):7.1f} s "
              f"{100 * diff.mean() / base.mean():+6.1f} % (per crowd {np.round(100 * diff / base, 1).tolist()})")


if __name__ == "__main__":
    main()
