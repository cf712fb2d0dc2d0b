"""Hazards: exits and areas closed by the operator (fire, smoke, a locked door), live or scheduled.

A :class:`Hazard` closes one exit or one polygon of the floor from ``start_s`` on.
:class:`HazardBook` holds the hazards of a floor (the server's live list, a simulated
scenario's schedule) and checks every new one against the floorplan; :meth:`HazardBook.closure`
compiles the hazards in force at a time onto the grid graph: the exits that are closed and the
penalty that makes every route leave a closed area by the shortest way and never enter one.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import count

import numpy as np
from skimage.draw import polygon as fill_polygon

from evac.core.errors import EvacError
from evac.routing.grid import GridGraph

MAX_VERTICES = 64
"""Most vertices a hazard polygon may have (bounds the validation's pairwise edge test)."""
AREA_PENALTY = 1000.0
"""Extra cost per metre walked inside a closed area, in metres of walking: a route leaves the area
by the shortest way out, then takes the shortest way to its exit, and never enters another one."""


class HazardError(EvacError):
    """A hazard that cannot be placed: unknown exit, bad polygon, unknown id."""


class NoExitLeft(HazardError):
    """The hazard would close every exit."""


@dataclass(frozen=True, kw_only=True)
class Hazard:
    """One closure.

    Attributes:
        id: identifier in its book (``h1``, ``h2``, ...).
        exit: name of the closed exit, or None for an area.
        polygon: ((x, y), ...) world metres of the closed area, or None for an exit.
        start_s: time the hazard comes into force (scenario time; 0 for live hazards).
    """

    id: str
    exit: str | None = None
    polygon: tuple[tuple[float, float], ...] | None = None
    start_s: float = 0.0

    def to_json(self) -> dict:
        """The hazard as the API lists it."""
        return {"id": self.id, "exit": self.exit,
                "polygon": None if self.polygon is None else [list(p) for p in self.polygon],
                "start_s": self.start_s}


@dataclass(frozen=True)
class Closure:
    """The hazards in force, compiled onto a grid graph.

    Attributes:
        key: the ids in force (equal keys, equal closures: used to cache fields).
        closed_exits: (exits,) True for each exit that is closed (by name or lying in a closed area).
        blocked: (nodes,) True for the nodes inside a closed area.
    """

    key: tuple[str, ...]
    closed_exits: np.ndarray
    blocked: np.ndarray

    def penalty(self, resolution: float) -> np.ndarray | None:
        """(nodes,) extra cost of entering each node, or None when no area is closed."""
        return self.blocked * (AREA_PENALTY * resolution) if self.blocked.any() else None


def _segments_cross(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> bool:
    """Whether segments pq and rs properly intersect or touch (collinear overlaps included)."""
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on(a, b, c):
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    o1, o2, o3, o4 = orient(p, q, r), orient(p, q, s), orient(r, s, p), orient(r, s, q)
    if o1 != o2 and o3 != o4:
        return True
    return bool((o1 == 0 and on(p, q, r)) or (o2 == 0 and on(p, q, s)) or (o3 == 0 and on(r, s, p))
                or (o4 == 0 and on(r, s, q)))


def check_polygon(points, *, extent: tuple[float, float, float, float]) -> np.ndarray:
    """The polygon as a (V, 2) array, checked: 3 to :data:`MAX_VERTICES` finite vertices inside the
    map's ``extent`` (x0, x1, y0, y1), a non-zero area, no edge crossing another.

    Raises:
        HazardError: naming what is wrong.
    """
    try:
        poly = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise HazardError("polygon must be a list of [x, y] pairs of numbers") from None
    if poly.ndim != 2 or poly.shape[1] != 2 or not 3 <= len(poly) <= MAX_VERTICES:
        raise HazardError(f"polygon must be 3 to {MAX_VERTICES} [x, y] pairs, got {np.shape(poly)}")
    if not np.isfinite(poly).all():
        raise HazardError("polygon vertices must be finite numbers")
    x0, x1, y0, y1 = extent
    outside = (poly[:, 0] < x0) | (poly[:, 0] > x1) | (poly[:, 1] < y0) | (poly[:, 1] > y1)
    if outside.any():
        x, y = poly[np.argmax(outside)]
        raise HazardError(f"polygon vertex ({x:.2f}, {y:.2f}) is outside the map "
                          f"(x {x0:.2f}..{x1:.2f}, y {y0:.2f}..{y1:.2f})")
    edges = len(poly)
    for i in range(edges):
        for j in range(i + 1, edges):
            if j == i + 1 or (i == 0 and j == edges - 1):  # neighbours share a vertex
                continue
            if _segments_cross(poly[i], poly[(i + 1) % edges], poly[j], poly[(j + 1) % edges]):
                raise HazardError(f"polygon is self-intersecting: edge {i} crosses edge {j}")
    area = 0.5 * abs(np.dot(poly[:, 0], np.roll(poly[:, 1], -1)) - np.dot(poly[:, 1], np.roll(poly[:, 0], -1)))
    if area < 1e-6:
        raise HazardError("polygon has no area")
    return poly


def blocked_nodes(graph: GridGraph, polygons: list[np.ndarray]) -> np.ndarray:
    """(nodes,) True for the nodes whose cells lie inside any of ``polygons``."""
    plan = graph.plan
    mask = np.zeros(plan.shape, dtype=bool)
    for poly in polygons:
        rows, cols = plan.world_to_cell(poly)
        rr, cc = fill_polygon(rows, cols, shape=plan.shape)
        mask[rr, cc] = True
    return mask[graph.cell_rc[:, 0], graph.cell_rc[:, 1]]


def compile_closure(graph: GridGraph, hazards: list[Hazard]) -> Closure:
    """The :class:`Closure` of ``hazards`` on ``graph``: an exit is closed when named or when any of its
    cells lies in a closed area."""
    names = graph.plan.exit_names()
    polygons = [np.asarray(h.polygon, dtype=float) for h in hazards if h.polygon is not None]
    blocked = blocked_nodes(graph, polygons) if polygons else np.zeros(graph.nodes, dtype=bool)
    closed = np.zeros(len(names), dtype=bool)
    for hazard in hazards:
        if hazard.exit is not None:
            closed[names.index(hazard.exit)] = True
    exit_nodes = graph.exit_of_node >= 0
    closed[np.unique(graph.exit_of_node[exit_nodes & blocked])] = True
    return Closure(key=tuple(h.id for h in hazards), closed_exits=closed, blocked=blocked)


class HazardBook:
    """The hazards of one floor, each checked when added.

    Arguments:
        graph: the floor's grid graph.
    """

    def __init__(self, graph: GridGraph) -> None:
        self.graph = graph
        self.hazards: dict[str, Hazard] = {}
        self.version = 0
        self._serial = count(1)

    def add(self, *, exit: str | None = None, polygon=None, start_s: float = 0.0) -> Hazard:
        """Close an exit (by name) or an area (polygon, world metres) from ``start_s`` on.

        Raises:
            HazardError: an unknown exit, a bad polygon, neither or both given.
            NoExitLeft: with the hazards already in the book, no exit would remain open.
        """
        plan = self.graph.plan
        if (exit is None) == (polygon is None):
            raise HazardError('a hazard is either {"exit": NAME} or {"polygon": [[x, y], ...]}')
        if exit is not None and exit not in plan.exit_names():
            raise HazardError(f"unknown exit {exit!r}; the floor's exits are {', '.join(plan.exit_names())}")
        if not np.isfinite(start_s) or start_s < 0:
            raise HazardError(f"start_s must be a finite time >= 0, got {start_s}")
        shape = None if polygon is None else tuple(map(tuple, check_polygon(polygon, extent=plan.extent).tolist()))
        hazard = Hazard(id=f"h{next(self._serial)}", exit=exit, polygon=shape, start_s=float(start_s))
        if compile_closure(self.graph, [*self.hazards.values(), hazard]).closed_exits.all():
            raise NoExitLeft("no exit would remain: this hazard together with those in force closes every exit")
        self.hazards[hazard.id] = hazard
        self.version += 1
        return hazard

    def remove(self, hazard_id: str) -> Hazard:
        """Lift a hazard.

        Raises:
            HazardError: for an id not in the book.
        """
        hazard = self.hazards.pop(hazard_id, None)
        if hazard is None:
            raise HazardError(f"no hazard {hazard_id!r}")
        self.version += 1
        return hazard

    def in_force(self, time_s: float = np.inf) -> list[Hazard]:
        """The hazards started by ``time_s``, in the order they were added."""
        return [h for h in self.hazards.values() if h.start_s <= time_s]

    def closure(self, time_s: float = np.inf) -> Closure:
        """The hazards in force at ``time_s`` compiled onto the graph."""
        return compile_closure(self.graph, self.in_force(time_s))
