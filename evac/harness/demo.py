"""``evac demo``: the main job on bundled data.

Routing picture: people are sampled in the classrooms of the bundled school floor (free space
cut off from the corridors when the doors are closed), a few rooms crowded, some already in the
corridors; everyone is routed congestion-aware (the cost-to-go field) and, for comparison, by
distance only. The picture and the routes go to ``out/demo/`` unless told otherwise.

Then (unless ``--routing-only``; ``make demo`` runs it all) the live system follows: the sample map of a bundled
floor is built (or reused from the cache), the server starts, a few headsets stream camera frames
and a crowd streams poses; their routes and latency are printed, a dashboard screenshot and a
density PNG are written, and the server stops (see :mod:`server.demo`).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from evac.floorplan.bundled import bundled
from evac.floorplan.model import Floorplan, room_areas
from evac.routing import Planner, build_graph
from evac.routing.plot import render_png
from evac.routing.route import route_crowd


def sample_crowd(plan: Floorplan, *, people: int = 300, crowded_rooms: int = 6,
                 crowded_share: float = 0.4, corridor_share: float = 0.2, seed: int = 0) -> np.ndarray:
    """World positions (people, 2): ``crowded_share`` packed into a few rooms,
    ``corridor_share`` already in the corridors (label 0 here), the rest spread over all rooms."""
    rng = np.random.default_rng(seed)
    labels, rooms = room_areas(plan)
    labels = np.where(plan.free & ~np.isin(labels, rooms), 0, labels)
    labels[~plan.free] = -1
    if len(rooms) == 0:
        crowded_share, corridor_share, rooms = 0.0, 1.0, np.zeros(1, dtype=int)
    packed = rng.choice(rooms, size=min(crowded_rooms, len(rooms)), replace=False)
    n_packed = int(round(people * crowded_share))
    n_corridor = int(round(people * corridor_share))
    spread = rng.choice(rooms, people - n_packed - n_corridor)
    room_of_person = np.concatenate([rng.choice(packed, n_packed), np.zeros(n_corridor, dtype=int), spread])
    xy = np.empty((people, 2))
    for room in np.unique(room_of_person):
        who = np.flatnonzero(room_of_person == room)
        cells = np.argwhere(labels == room)
        pick = cells[rng.integers(len(cells), size=len(who))]
        jitter = rng.uniform(-0.45, 0.45, size=(len(who), 2)) * plan.resolution
        xy[who] = plan.cell_to_world(pick[:, 0], pick[:, 1]) + jitter
    return xy


def run(args: argparse.Namespace) -> int:
    """Route the sample crowd, write the picture and routes, print a summary."""
    plan = bundled(args.floor)
    out_dir = Path(args.out)
    started = time.perf_counter()
    planner = Planner(build_graph(plan))
    xy = sample_crowd(plan, people=args.people, seed=args.seed)
    aware = route_crowd(planner, xy, algorithm="field")
    distance_only = route_crowd(planner, xy, algorithm="field", use_density=False)
    picture = out_dir / "demo.png"
    render_png(plan, density=aware.density, routes=aware.routes, agents_xy=xy, out=picture,
               title=f"{len(xy)} people on '{plan.name}': congestion-aware routes")
    (out_dir / "routes.json").write_text(json.dumps(aware.to_json()))
    counts = {name: Counter(r.exit for r in crowd.routes) for name, crowd in
              (("congestion-aware", aware), ("distance-only", distance_only))}
    moved = sum(a.exit != d.exit for a, d in zip(aware.routes, distance_only.routes))
    for name, count in counts.items():
        print(f"{name:>16}: " + ", ".join(f"{e}={count.get(e, 0)}" for e in plan.exit_names()))
    print(f"{moved} of {len(xy)} people sent to another exit than the nearest because of congestion")
    print(f"picture: {picture.resolve()}\nroutes:  {(out_dir / 'routes.json').resolve()}"
          f"\n({time.perf_counter() - started:.1f} s)")
    if not args.routing_only:
        from evac.harness.live import ServerDemoConfig, run_server_demo

        print(f"\nlive server on '{args.server_floor}': {args.headsets} headsets streaming frames, "
              f"{args.crowd} people streaming poses for {args.seconds:g} s")
        run_server_demo(ServerDemoConfig(floor=args.server_floor, out=out_dir, headsets=args.headsets,
                                         crowd=args.crowd, seconds=args.seconds, progress=not args.quiet))
    return 0
