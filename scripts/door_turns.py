"""How many people a door passes when everyone turns the same way behind it, in both engines
(docs/results/simulation.md, "Re-planned every 20 s", the side finding).

A 20 m x 15.5 m room of 300 people opens by one door onto the middle of a 3 m corridor with an exit
at each end and one straight across from the door. Everyone is sent straight across, all to the
west exit (one turn), or each to the exit on their side (both turns); the door's flow is the middle
80 % of the people through it over the time they took.

    python scripts/door_turns.py --seeds 0,1 --doors 1.5,3.0    # repository root
"""

from __future__ import annotations

import argparse

import numpy as np

from evac.floorplan.model import Floorplan, Region
from evac.routing.grid import GridGraph, build_graph
from evac.routing.policy import Advice, LiveState, Policy
from evac.sim.crowd import CrowdSim
from evac.sim.jps import run_jupedsim

RESOLUTION_M = 0.5
SIZE_M = (40.0, 24.0)
CORRIDOR = (0.0, 20.0, 40.0, 23.0)
ROOM = (10.0, 4.0, 30.0, 19.5)
PEOPLE = 300
TURNS = {"straight": "all to the exit across the corridor", "one turn": "all to the west exit",
         "both turns": "each to the exit on their side"}


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def room_and_corridor(door_m: float) -> Floorplan:
    """The room, its door of ``door_m`` in the middle of its north wall, the corridor and exits W, E, N."""
    width, height = SIZE_M
    free = np.zeros((int(height / RESOLUTION_M), int(width / RESOLUTION_M)), dtype=bool)
    for x0, y0, x1, y1 in (CORRIDOR, ROOM, (20 - door_m / 2, ROOM[3], 20 + door_m / 2, CORRIDOR[1])):
        free[int((height - y1) / RESOLUTION_M):int((height - y0) / RESOLUTION_M),
             int(x0 / RESOLUTION_M):int(x1 / RESOLUTION_M)] = True
    x0, y0, x1, y1 = CORRIDOR
    exits = [Region("W", _box(x0, y0, x0 + RESOLUTION_M, y1)), Region("E", _box(x1 - RESOLUTION_M, y0, x1, y1)),
             Region("N", _box(20 - door_m / 2, y1 - RESOLUTION_M, 20 + door_m / 2, y1))]
    return Floorplan(free=free, resolution=RESOLUTION_M, origin=(0.0, 0.0), exits=exits, name="door-turns")


class Assigned(Policy):
    """Everyone to a fixed exit."""

    def __init__(self, graph: GridGraph, exits: np.ndarray) -> None:
        super().__init__(graph)
        self.exits, self.name = exits, "assigned"

    def plan(self, state: LiveState) -> Advice:
        return Advice(exits=self.exits.copy(), fields=self.distance(state.closure))


def starts(seed: int) -> np.ndarray:
    """``PEOPLE`` positions in the room, on a jittered 0.9 m lattice."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.arange(ROOM[0] + 0.6, ROOM[2] - 0.5, 0.9), np.arange(ROOM[1] + 0.6, ROOM[3] - 0.5, 0.9))
    lattice = np.c_[xs.ravel(), ys.ravel()]
    return lattice[rng.choice(len(lattice), PEOPLE, replace=False)] + rng.uniform(-0.1, 0.1, (PEOPLE, 2))


def door_flow_ps(plan: Floorplan, xy: np.ndarray, turn: str, engine: str) -> float:
    """Persons per second through the door: the middle 80 % of the people over the time they took."""
    exits = {"straight": np.full(len(xy), 2), "one turn": np.zeros(len(xy), dtype=int),
             "both turns": (xy[:, 0] > 20).astype(int)}[turn]
    graph = build_graph(plan)
    through: dict[int, float] = {}

    def observe(t: float, now: np.ndarray, active: np.ndarray) -> None:
        for person in np.flatnonzero(active & (now[:, 1] > CORRIDOR[1])):
            through.setdefault(int(person), t)

    policy = Assigned(graph, exits)
    if engine == "jupedsim":
        run_jupedsim(plan, xy, policy, observer=observe)
    else:
        CrowdSim(graph).run(xy, policy, observer=observe)
    times = np.sort(list(through.values()))
    first, last = times[int(0.1 * len(times))], times[int(0.9 * len(times)) - 1]
    return 0.8 * len(times) / (last - first)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1", help="comma-separated crowd seeds")
    parser.add_argument("--doors", default="1.5,3.0", help="comma-separated door widths, m")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    print("| door | behind it | own: persons/s (per m) | JuPedSim: persons/s (per m) |")
    print("|---|---|---|---|")
    for door_m in (float(d) for d in args.doors.split(",")):
        plan = room_and_corridor(door_m)
        for turn in TURNS:
            cells = []
            for engine in ("own", "jupedsim"):
                flows = [door_flow_ps(plan, starts(seed), turn, engine) for seed in seeds]
                cells.append(f"{np.mean(flows):.2f} ({np.mean(flows) / door_m:.2f}); "
                             + " / ".join(f"{f:.2f}" for f in flows))
            print(f"| {door_m:g} m | {turn}: {TURNS[turn]} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
