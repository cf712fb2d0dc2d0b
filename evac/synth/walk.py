"""Walks through a building: a systematic mapping tour, or an evacuee-like query walk.

- ``mapping``: start at an exit and walk every corridor between neighbouring
  places once each way (Tarry's algorithm on the graph of places), so no
  corridor is seen facing one way only; on first reaching a place, visit it:
  a room (walk in, walk a loop around the room's middle looking ahead so every
  wall is seen from moving viewpoints, walk it back the other way looking
  across the room, walk out), a corridor junction or end (look both ways), the
  inside of an exit (sidestep across in front of it, look around); return to
  the start exit, like someone recording a building to map it. (Turning on
  the spot gives no parallax, so walls seen only that way could not be
  triangulated; walls seen only from along them cannot be matched from across
  the room.)
- ``query``: start somewhere else on the floor (seeded), look around briefly,
  and walk the cheapest route to the nearest exit, glancing around at junctions.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy import ndimage
from scipy.sparse import csgraph
from skimage.morphology import skeletonize

from evac.core.trajectory import Trajectory
from evac.floorplan.model import Floorplan
from evac.synth.building import Building, corridor_rooms
from evac.synth.motion import LookAround, MotionConfig, Leg, Stroll, animate
from evac.synth.route import RouteError, RoutePlanner

MIN_ROOM_AREA = 2.0
"""Free areas smaller than this (m^2) are not rooms worth visiting."""
PLACE_SPACING = 4.0
"""Corridor junctions and ends closer than this (m) merge into one place."""
EXIT_STAND_BACK = 2.5
"""Mapping walks look around this far (m) inside each exit."""
EXIT_STOP = EXIT_STAND_BACK
"""A query walk ends this far (m) before the exit's outer edge: where the mapping walk stands to look
round the exit (nearer, the view is the featureless outside, which no map covers)."""
MIN_QUERY_WALK = 2.0
"""A query walk walks at least this far (m)."""
JUNCTION_REACH = 1.2
"""A query walk passing a junction this close (m) stops to look around."""
EXIT_SIDESTEP = 0.6
"""Mapping walks sidestep this far (m) each way in front of each exit."""
ROOM_LOOP_WALL_GAP = 1.3
"""A mapping walk's loop round a room keeps this far (m) from the room's walls."""
BETWEEN_SLACK = 2.0
"""A corridor place lies between two others when passing it costs at most this much (m) more."""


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
    faces: np.ndarray | None = None
    """For exits: the exit's centre (the mapping walk sidesteps in front of it, facing it)."""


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
            places.append(Place(PlaceKind.EXIT, open_xy[best], faces=np.mean(region.polygon, axis=0)))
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
    """From a random exit along every corridor both ways, into every room, and back to the exit."""
    exits = [i for i, p in enumerate(places) if p.kind == PlaceKind.EXIT]
    if not exits:
        raise RouteError("the floorplan has no exit the walk could start from")
    start = exits[int(rng.integers(len(exits)))]
    nodes = np.array([planner.node(p.xy) for p in places])
    costs = planner.costs_from(nodes)[:, nodes]
    costs = np.minimum(costs, costs.T)
    members = np.flatnonzero(np.isfinite(costs[start]))
    order = tour_both_ways(_place_graph(costs, places, members), start, costs)
    paths: dict[tuple[int, int], np.ndarray] = {}
    legs: list[Leg] = [LookAround(LOOKS[PlaceKind.EXIT])]
    visited = {start}
    for step, (a, b) in enumerate(zip(order[:-1], order[1:])):
        if (a, b) not in paths:
            paths[a, b] = planner.smooth(planner.path(int(nodes[a]), int(nodes[b])))
            paths[b, a] = paths[a, b][::-1]
        legs.append(Stroll(paths[a, b]))
        if b not in visited or step == len(order) - 2:  # the start exit is visited on coming back
            legs += _stop_legs(planner, places[b], rng)
        visited.add(b)
    return legs


def _stop_legs(planner: RoutePlanner, place: Place, rng: np.random.Generator) -> list[Leg]:
    """What the mapping walk does on reaching a place: a room's loops, an exit's sidestep, a look round."""
    loop = _room_loop(planner, place, rng) if place.kind == PlaceKind.ROOM else None
    if loop is not None:
        return _room_legs(planner, place, loop)
    sweep = _exit_sweep(planner, place) if place.kind == PlaceKind.EXIT else None
    return ([Stroll(sweep, gaze=place.faces)] if sweep is not None else []) + [_look(place.kind, rng)]


def _place_graph(costs: np.ndarray, places: list[Place], members: np.ndarray) -> dict[int, set[int]]:
    """Neighbouring places: corridor places with no other one between them, and each room with its nearest.

    Corridor places (junctions, ends, exits) ``a`` and ``b`` are neighbours when passing by any other
    costs more than BETWEEN_SLACK over the cheapest path; a minimum spanning tree keeps the graph
    connected. Rooms hang off their nearest corridor place, so each is walked into and out of once.
    """
    corridor = np.array([i for i in members if places[i].kind != PlaceKind.ROOM])
    rooms = [int(i) for i in members if places[i].kind == PlaceKind.ROOM]
    edges: dict[int, set[int]] = {int(i): set() for i in members}

    def link(a: int, b: int) -> None:
        edges[a].add(b)
        edges[b].add(a)

    sub = costs[np.ix_(corridor, corridor)]
    for i, j in zip(*np.triu_indices(len(corridor), 1)):
        detour = sub[i] + sub[:, j] - sub[i, j]
        detour[[i, j]] = np.inf
        if detour.min() > BETWEEN_SLACK:
            link(int(corridor[i]), int(corridor[j]))
    tree = csgraph.minimum_spanning_tree(sub).tocoo()
    for i, j in zip(tree.row, tree.col):
        link(int(corridor[i]), int(corridor[j]))
    for room in rooms:
        link(room, int(corridor[np.argmin(costs[room, corridor])]))
    return edges


def tour_both_ways(edges: dict[int, set[int]], start: int, costs: np.ndarray) -> list[int]:
    """A closed walk from ``start`` along every edge once in each direction (Tarry's algorithm).

    It never takes an edge twice the same way, and leaves a place by the edge it first came in by
    only when no other is left; of the others it takes the cheapest.
    """
    todo = {(a, b) for a, ends in edges.items() for b in ends}
    came_from: dict[int, int | None] = {start: None}
    order = [start]
    while True:
        here = order[-1]
        back = came_from[here]
        options = [b for b in edges[here] if (here, b) in todo and b != back]
        if not options and back is not None and (here, back) in todo:
            options = [back]
        if not options:
            return order
        nxt = min(options, key=lambda b: costs[here, b])
        todo.discard((here, nxt))
        came_from.setdefault(nxt, here)
        order.append(nxt)


def _exit_sweep(planner: RoutePlanner, place: Place) -> np.ndarray | None:
    """A sidestep across the corridor in front of an exit and back (the walker keeps facing the exit).

    The exit end is otherwise seen only while walking straight at it, where image motion (and so
    triangulation parallax) vanishes; stepping sideways gives its walls and signs parallax.
    Returns None where the corridor is too narrow.
    """
    towards = place.faces - place.xy
    side = np.array([-towards[1], towards[0]]) / max(float(np.linalg.norm(towards)), 1e-9)
    reach = min(EXIT_SIDESTEP, float(planner.clearance_at(place.xy[None])[0]) - 0.4)
    if reach < 0.3:
        return None
    sweep = planner.smooth(place.xy + np.outer([0.0, reach, -reach, 0.0], side))
    return sweep if planner.clearance_at(sweep).min() >= 0.3 else None


def _room_legs(planner: RoutePlanner, room: Place, ring: np.ndarray) -> list[Leg]:
    """From the room's middle to the ring, round it looking ahead, back round it looking at the middle, out."""
    middle = room.xy[None]
    return [Stroll(planner.smooth(np.concatenate([middle, ring[:1]]))), Stroll(ring),
            Stroll(ring[::-1], gaze=room.xy), Stroll(planner.smooth(np.concatenate([ring[:1], middle])))]


def _room_loop(planner: RoutePlanner, room: Place, rng: np.random.Generator) -> np.ndarray | None:
    """A closed ring once round the room, ROOM_LOOP_WALL_GAP from its walls, from the corner nearest its middle.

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
    ring = planner.smooth(corners[[(first + turn * k) % 4 for k in range(5)]])
    if planner.clearance_at(ring).min() < 0.5:
        return None
    return ring


def query_legs(planner: RoutePlanner, places: list[Place], rng: np.random.Generator) -> list[Leg]:
    """From a random open spot to the nearest exit, pausing at junctions on the way."""
    path = _escape_path(planner, rng)
    junctions = [p.xy for p in places if p.kind == PlaceKind.JUNCTION]
    stops = _stops_along(path, junctions)
    legs: list[Leg] = [LookAround((float(rng.uniform(-60, -30)), float(rng.uniform(30, 60)), 0.0))]
    for a, b in zip([0, *stops], [*stops, len(path) - 1]):
        if b - a >= 2:
            legs.append(Stroll(path[a : b + 1]))
            if b != len(path) - 1:
                legs.append(_look(PlaceKind.JUNCTION, rng, scale=0.6))
    return legs


def _escape_path(planner: RoutePlanner, rng: np.random.Generator, *, tries: int = 100) -> np.ndarray:
    """The route from a random open spot to the nearest exit, ending EXIT_STOP before it.

    Spots whose route is shorter than EXIT_STOP + MIN_QUERY_WALK are drawn again.
    """
    rows, cols = np.nonzero(planner.clearance >= 0.6)
    step = 0.05  # RoutePlanner.smooth resamples every 5 cm
    for _ in range(tries):
        pick = int(rng.integers(len(rows)))
        path = planner.smooth(planner.path_to_exit(int(planner.graph.node_of_cell[rows[pick], cols[pick]])), step=step)
        if (len(path) - 1) * step >= EXIT_STOP + MIN_QUERY_WALK:
            return path[: len(path) - int(EXIT_STOP / step)]
    raise RouteError(f"no open spot lies more than {EXIT_STOP + MIN_QUERY_WALK:.1f} m from an exit")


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
