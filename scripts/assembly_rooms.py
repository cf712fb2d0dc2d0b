"""Where the time goes in the assembly scenario: the crowd of seed 0 at 0.06 people/m^2 under
``nearest`` on the bundled school and the paper's map, drawn at four moments, with the time the
last person leaves the three largest rooms (docs/results/simulation.md, "Assembly").

    python scripts/assembly_rooms.py docs/sim/assembly_rooms.png    # repository root, ../shared beside it
"""

from __future__ import annotations

import sys

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from evac import floorplan  # noqa: E402
from evac.routing.grid import build_graph  # noqa: E402
from evac.routing.network import build_network  # noqa: E402
from evac.routing.policy import make_policy  # noqa: E402
from evac.sim.crowd import CrowdSim  # noqa: E402
from evac.sim.experiment import trial_starts  # noqa: E402
from evac.sim.scenario import largest_rooms, load_scenario  # noqa: E402
from evac.sim.spawn import agents_for_density  # noqa: E402

FLOORS = [("bundled school", "evac/data/floorplans/school/map.yaml", (15, 45, 90, 115)),
          ("paper's map", "../shared/floorplans/paper_school/map.yaml", (15, 40, 70, 95))]
"""Floor name, floorplan and the moments drawn (s)."""


def evacuate(path: str, times: tuple[int, ...]):
    """The floorplan, its three largest rooms, the positions inside at ``times``, the egress time and
    when the rooms emptied."""
    plan = floorplan.load(path)
    graph = build_graph(plan)
    starts = trial_starts(plan, agents_for_density(plan, 0.06), 0, 1, load_scenario("assembly"))[0]
    rooms, snaps, rooms_empty = largest_rooms(plan), {}, [0.0]

    def observe(t: float, xy: np.ndarray, active: np.ndarray) -> None:
        rows, cols = plan.world_to_cell(xy[active])
        inside = plan.in_bounds(rows, cols)
        if rooms[rows[inside], cols[inside]].any():
            rooms_empty[0] = t
        for moment in times:
            if moment not in snaps and t >= moment:
                snaps[moment] = xy[active].copy()

    record = CrowdSim(graph).run(starts, make_policy("nearest", graph, network=build_network(plan)), observer=observe)
    return plan, rooms, snaps, record.egress_s, rooms_empty[0]


def main(out: str) -> None:
    fig, axes = plt.subplots(len(FLOORS), 4, figsize=(14, 8.4))
    for row, (name, path, times) in zip(axes, FLOORS):
        plan, rooms, snaps, egress_s, empty_s = evacuate(path, times)
        print(f"{name}: egress {egress_s:.1f} s, the rooms empty at {empty_s:.1f} s")
        (x0, y0), (height, width) = plan.origin, plan.shape
        extent = [x0, x0 + width * plan.resolution, y0, y0 + height * plan.resolution]
        for ax, moment in zip(row, times):
            ax.imshow(np.where(plan.free, 0.85, 0.15) + 0.15 * rooms, origin="upper", extent=extent, cmap="gray",
                      vmin=0, vmax=1)
            inside = snaps.get(moment, np.zeros((0, 2)))
            ax.plot(inside[:, 0], inside[:, 1], ".", ms=2.5, color="tab:red")
            for region in plan.exits:
                ax.annotate(region.name, region.centre, color="tab:blue", fontsize=11, weight="bold")
            ax.set_title(f"{name}, t = {moment} s: {len(inside)} inside", fontsize=10)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("Assembly, 0.06 people/m^2, nearest exit (seed 0): the three largest rooms (white) empty through "
                 "their doors,\nthen the last people walk to an exit; best looks the same", fontsize=11)
    fig.tight_layout(rect=[0, 0, 1, 0.93], h_pad=2.0)
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main(sys.argv[1])
