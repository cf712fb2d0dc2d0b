"""Walks through a building: a systematic mapping tour, or an evacuee-like query walk.

- ``mapping``: start at an exit, visit every room (walk in, walk a loop around
  the room's middle so every wall is seen from moving viewpoints, walk out) and
  every corridor junction and end (look both ways), in a short tour order, like
  someone recording a building to map it. (Turning on the spot gives no
  parallax, so walls seen only that way could not be triangulated.)
- ``query``: start somewhere else on the floor (seeded), look around briefly,
  and walk the cheapest route to the nearest exit, glancing around at junctions.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy import ndimage
from skimage.morphology import skeletonize

from evac.trajectory import Trajectory
from floorplan.model import Floorplan
from synth.building import Building, corridor_rooms
from synth.motion import LookAround, MotionConfig, Leg, Stroll, animate
from synth.route import RouteError, RoutePlanner

MIN_ROOM_AREA = 2.0
"""Free areas smaller than this (m^2) are not rooms worth visiting."""
PLACE_SPACING = 4.0
"""Corridor junctions and ends closer than this (m) merge into one place."""
EXIT_STAND_BACK = 2.5
"""Mapping walks look around this far (m) inside each exit."""
EXIT_STOP = 1.0
"""A query walk ends this far (m) before the exit's outer edge (the map ends there)."""
JUNCTION_REACH = 1.2
"""A query walk passing a junction this close (m) stops to look around."""
ROOM_LOOP_WALL_GAP = 1.3
"""A mapping walk's loop round a room keeps this far (m) from the room's walls."""


class WalkKind(str, Enum):
    """Which walk to make."""

    MAPPING = "mapping"
    QUERY = "query"


class PlaceKind(Enum):
    """Where the walker stops."""

    ROOM = "room"
    JUNCTION = "junction"
    EXIT = "exit"


@dataclass(frozen=True)
class Place:
    """A spot to stop at."""

    kind: PlaceKind
    xy: np.ndarray
    extent: tuple[float, float, float, float] | None = None
    """For rooms: world bounds (xmin, ymin, xmax, ymax) of the room's floor."""


LOOKS = {
    PlaceKind.ROOM: (120.0, 240.0, 360.0),
    PlaceKind.JUNCTION: (55.0, -55.0, 0.0),
    PlaceKind.EXIT: (50.0, -50.0, 180.0),  # then face back inside: the view out shows nothing to map
}
"""Head-turn offsets (deg) at each kind of place; rooms get a full turn."""


def make_walk(building: Building, kind: WalkKind, *, fps: float, seed: int,
              seconds: float | None = None, motion: MotionConfig = MotionConfig()) -> Trajectory:
    """Camera trajectory of a walk through the building.

    Arguments:
        building: the extruded floorplan.
        kind: mapping tour or query walk.
        fps: frame rate of the poses.
        seed: makes the walk (start, order, pace, head motion) reproducible.
        seconds: cut after this long (None: the whole walk).
        motion: how the person moves.
    """
    planner = RoutePlanner(building.plan)
    places = find_places(building, planner)
    rng = np.random.default_rng(seed)
    legs = mapping_legs(planner, places, rng) if kind == WalkKind.MAPPING else query_legs(planner, places, rng)
    return animate(legs, fps=fps, seed=seed, max_seconds=seconds, config=motion)


def find_places(building: Building, planner: RoutePlanner) -> list[Place]:
    """Room centres (most open spot), corridor junctions and ends, and the inside of every exit."""
    plan = building.plan
    rooms = building.room_of_cell
    corridor_labels = np.array(sorted(corridor_rooms(building)), dtype=int)
    corridor = np.isin(rooms, corridor_labels) & (rooms >= 0)
    places: list[Place] = []
    for label in np.setdiff1d(np.unique(rooms[rooms >= 0]), corridor_labels):
        cells = rooms == label
        if cells.sum() * plan.resolution**2 < MIN_ROOM_AREA:
            continue
        best = np.unravel_index(np.argmax(np.where(cells, planner.clearance, -1)), cells.shape)
        rc = np.argwhere(cells)
        (x0, y0), (x1, y1) = plan.cell_to_world(rc[:, 0], rc[:, 1]).min(0), plan.cell_to_world(rc[:, 0], rc[:, 1]).max(0)
        places.append(Place(PlaceKind.ROOM, plan.cell_to_world(*best), extent=(x0, y0, x1, y1)))
    exit_centres = [np.mean(region.polygon, axis=0) for region in plan.exits]
    places += [p for p in _corridor_places(plan, corridor, planner)  # exits get their own stop
               if all(np.linalg.norm(p.xy - c) > EXIT_STAND_BACK + 1.0 for c in exit_centres)]
    rc = np.argwhere(corridor & (planner.clearance >= 0.5))
    open_xy = plan.cell_to_world(rc[:, 0], rc[:, 1])
    for region in plan.exits:  # stand back from the doorway: a view out of it shows nothing to map
        distance = np.linalg.norm(open_xy - np.mean(region.polygon, axis=0), axis=1)
        best = int(np.argmin(np.abs(distance - EXIT_STAND_BACK)))
        if abs(distance[best] - EXIT_STAND_BACK) < 1.5:
            places.append(Place(PlaceKind.EXIT, open_xy[best]))
    return places


def _corridor_places(plan: Floorplan, corridor: np.ndarray, planner: RoutePlanner) -> list[Place]:
    """Junctions and dead ends of the corridors' skeleton, thinned to PLACE_SPACING."""
    skeleton = skeletonize(corridor & (planner.clearance >= 0.5))
    neighbours = ndimage.convolve(skeleton.astype(int), np.ones((3, 3), int), mode="constant") - 1
    special = skeleton & ((neighbours == 1) | (neighbours >= 3))
    rc = np.argwhere(special)
    xy = plan.cell_to_world(rc[:, 0], rc[:, 1])
    order = np.argsort(-planner.clearance[rc[:, 0], rc[:, 1]])  # prefer the most open spots
    kept: list[np.ndarray] = []
    for point in xy[order]:
        if all(np.linalg.norm(point - other) >= PLACE_SPACING for other in kept):
            kept.append(point)
    return [Place(PlaceKind.JUNCTION, point) for point in kept]


def mapping_legs(planner: RoutePlanner, places: list[Place], rng: np.random.Generator) -> list[Leg]:
    """Tour every place from a random exit, nearest-first then improved by 2-opt."""
    exits = [i for i, p in enumerate(places) if p.kind == PlaceKind.EXIT]
    if not exits:
        raise RouteError("the floorplan has no exit the walk could start from")
    start = exits[int(rng.integers(len(exits)))]
    nodes = np.array([planner.node(p.xy) for p in places])
    costs = planner.costs_from(nodes)[:, nodes]
    reachable = np.isfinite(costs[start])
    order = _tour(np.where(np.isfinite(costs), costs, 1e9), start, np.flatnonzero(reachable))
    legs: list[Leg] = [LookAround(LOOKS[PlaceKind.EXIT])]
    for a, b in zip(order[:-1], order[1:]):
        arrival = planner.smooth(planner.path(int(nodes[a]), int(nodes[b])))
        legs.append(Stroll(arrival))
        loop = _room_loop(planner, places[b], rng) if places[b].kind == PlaceKind.ROOM else None
        legs.append(Stroll(loop) if loop is not None else _look(places[b].kind, rng))
    return legs


def _room_loop(planner: RoutePlanner, room: Place, rng: np.random.Generator) -> np.ndarray | None:
    """A walk from the room's middle once round the room, ROOM_LOOP_WALL_GAP from its walls, and back.

    Walking along the walls (corners rounded) keeps walking pace and sees every wall from moving
    viewpoints. Returns None where the room is too small or not rectangular enough for the loop
    (the walker then looks around instead).
    """
    x0, y0, x1, y1 = room.extent
    x0, y0, x1, y1 = x0 + ROOM_LOOP_WALL_GAP, y0 + ROOM_LOOP_WALL_GAP, x1 - ROOM_LOOP_WALL_GAP, y1 - ROOM_LOOP_WALL_GAP
    if x1 - x0 < 1.0 or y1 - y0 < 1.0:
        return None
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    first = int(np.argmin(np.linalg.norm(corners - room.xy, axis=1)))
    turn = 1 if rng.random() < 0.5 else -1
    ring = corners[[(first + turn * k) % 4 for k in range(5)]]
    loop = planner.smooth(np.concatenate([room.xy[None], ring, room.xy[None]]))
    if planner.clearance_at(loop).min() < 0.5:
        return None
    return loop


def query_legs(planner: RoutePlanner, places: list[Place], rng: np.random.Generator) -> list[Leg]:
    """From a random open spot to the nearest exit, pausing at junctions on the way."""
    rows, cols = np.nonzero(planner.clearance >= 0.6)
    pick = int(rng.integers(len(rows)))
    start = int(planner.graph.node_of_cell[rows[pick], cols[pick]])
    path = planner.smooth(planner.path_to_exit(start))
    path = path[: max(len(path) - int(EXIT_STOP / 0.05), 2)]  # stop in the doorway, not out in the void
    junctions = [p.xy for p in places if p.kind == PlaceKind.JUNCTION]
    stops = _stops_along(path, junctions)
    legs: list[Leg] = [LookAround((float(rng.uniform(-60, -30)), float(rng.uniform(30, 60)), 0.0))]
    for a, b in zip([0, *stops], [*stops, len(path) - 1]):
        if b - a >= 2:
            legs.append(Stroll(path[a : b + 1]))
            if b != len(path) - 1:
                legs.append(_look(PlaceKind.JUNCTION, rng, scale=0.6))
    return legs


def _look(kind: PlaceKind, rng: np.random.Generator, *, scale: float = 1.0) -> LookAround:
    """The look-around for a place kind, mirrored at random."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    offsets = tuple(sign * o * (scale if kind != PlaceKind.ROOM else 1.0) for o in LOOKS[kind])
    return LookAround(offsets, hold=float(rng.uniform(0.3, 0.9)), pitch=float(rng.uniform(-4, 6)))


def _stops_along(path: np.ndarray, points: list[np.ndarray]) -> list[int]:
    """Indices of the path points closest to each of ``points`` within JUNCTION_REACH, in path order."""
    stops = []
    for point in points:
        distance = np.linalg.norm(path - point, axis=1)
        index = int(np.argmin(distance))
        if distance[index] <= JUNCTION_REACH and 0 < index < len(path) - 1:
            stops.append(index)
    return sorted(set(stops))


def _tour(costs: np.ndarray, start: int, members: np.ndarray) -> list[int]:
    """An open tour from ``start`` through ``members``: nearest neighbour, then 2-opt."""
    todo = set(int(m) for m in members) - {start}
    order = [start]
    while todo:
        here = order[-1]
        nxt = min(todo, key=lambda j: costs[here, j])
        order.append(nxt)
        todo.remove(nxt)
    improved = True
    while improved:
        improved = False
        for i in range(1, len(order) - 1):
            for j in range(i + 1, len(order)):
                a, b = order[i - 1], order[i]
                c, d = order[j], order[j + 1] if j + 1 < len(order) else None
                before = costs[a, b] + (costs[c, d] if d is not None else 0.0)
                after = costs[a, c] + (costs[b, d] if d is not None else 0.0)
                if after < before - 1e-9:
                    order[i : j + 1] = order[i : j + 1][::-1]
                    improved = True
    return order
