"""Generated test floors: varied, plausible floorplans nobody tuned on, one per (kind, seed).

A floor is a rectangle of outer walls crossed by corridors; the bands between corridors and
outer walls are rows of rooms, each with a door onto the corridor it faces; some rows hold an
open hall (a gym, an open-plan office) with two doors instead. Exits are openings in the outer
wall at corridor ends or on a hall's outer wall.

- ``office``: one spine corridor (often a cross corridor too), rooms 3-6.5 m wide, sometimes an
  open-plan area; 2-4 exits.
- ``school``: two parallel corridors joined by a cross corridor, classrooms 6.5-9 m wide on both
  sides (the middle band double-loaded), a gym; 3-5 exits.
- ``hall``: a deep band holding one large hall and a few side rooms, small rooms across the
  corridor; 3-5 exits, some straight out of the hall.
- ``mixed``: one spine; classrooms, offices and a hall on its two sides; 2-5 exits.

Everything is drawn on the cell grid of :data:`RESOLUTION` with one-cell walls, so walls and
doors land on exact cells. The same kind and seed always give the same floor.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from evac.floorplan.check import check
from evac.floorplan.io import validate
from evac.floorplan.model import Floorplan, FloorplanError
from evac.floorplan.sketch import Sketch

RESOLUTION = 0.25
"""Metres per cell of generated floors (one-cell walls), as the bundled small floor."""
DOOR_WIDTH = 1.5
"""Width of room doors (m), as on the bundled floors."""
MIN_ROOM_WIDTH = 3.0
"""No room is narrower than this (m): a mapping walk loops round inside every room."""


class FloorKind(str, Enum):
    """What sort of building to draw."""

    OFFICE = "office"
    SCHOOL = "school"
    HALL = "hall"
    MIXED = "mixed"


@dataclass(frozen=True, kw_only=True)
class KindSpec:
    """How one kind of floor is drawn.

    Attributes:
        width: (min, max) building width in x (m).
        height: (min, max) building depth in y (m).
        spines: east-west corridors (1 or 2).
        cross: chance of a north-south corridor from the south to the north wall (1 with two spines,
            which it joins).
        corridor: (min, max) corridor width (m).
        room: (min, max) room width along the corridor (m).
        halls: how many rows get an open hall.
        hall: (min, max) hall width along the corridor (m).
        exits: (min, max) number of exits.
        deep_south: share of the depth (below the spine) given to the south band, (min, max).
    """

    width: tuple[float, float]
    height: tuple[float, float]
    spines: int
    cross: float
    corridor: tuple[float, float]
    room: tuple[float, float]
    halls: int
    hall: tuple[float, float]
    exits: tuple[int, int]
    deep_south: tuple[float, float] = (0.42, 0.58)


KINDS: dict[FloorKind, KindSpec] = {
    FloorKind.OFFICE: KindSpec(width=(26, 38), height=(16, 24), spines=1, cross=0.5, corridor=(2.0, 3.0),
                               room=(3.0, 6.5), halls=1, hall=(9, 13), exits=(2, 4)),
    FloorKind.SCHOOL: KindSpec(width=(40, 56), height=(30, 38), spines=2, cross=1.0, corridor=(2.5, 3.5),
                               room=(6.5, 9.0), halls=1, hall=(14, 20), exits=(3, 5)),
    FloorKind.HALL: KindSpec(width=(24, 34), height=(18, 26), spines=1, cross=0.0, corridor=(2.5, 3.5),
                             room=(3.0, 5.0), halls=1, hall=(14, 22), exits=(3, 5), deep_south=(0.6, 0.7)),
    FloorKind.MIXED: KindSpec(width=(30, 44), height=(20, 28), spines=1, cross=0.6, corridor=(2.0, 3.0),
                              room=(3.5, 8.5), halls=1, hall=(10, 16), exits=(2, 5)),
}
"""The drawing parameters of each :class:`FloorKind`."""


@dataclass(frozen=True)
class _Row:
    """A row of rooms between wall lines (grid-line indices ``x0 < x1``, ``y0 < y1``, counted from the
    south-west), with doors in the wall at ``door_y`` (``y0`` or ``y1``)."""

    x0: int
    x1: int
    y0: int
    y1: int
    door_y: int
    touches_south: bool
    touches_north: bool


def generate(kind: FloorKind | str, seed: int) -> Floorplan:
    """Draw the floor of ``kind`` for ``seed`` (deterministic).

    Raises:
        FloorplanError: for an unknown kind.
    """
    try:
        kind = FloorKind(kind)
    except ValueError:
        raise FloorplanError(f"unknown floor kind {kind!r}; one of {[k.value for k in FloorKind]}") from None
    rng = np.random.default_rng([list(FloorKind).index(kind), seed])
    spec = KINDS[kind]
    cols, rows = _cells(rng.uniform(*spec.width)), _cells(rng.uniform(*spec.height))
    sketch = Sketch(width=cols * RESOLUTION, height=rows * RESOLUTION, resolution=RESOLUTION, wall=RESOLUTION)
    spines = _spines(spec, rows, rng)
    cross = _cross(spec, cols, rng) if spec.spines == 2 or rng.random() < spec.cross else None
    rows_of_rooms = _rows(spines, cross, cols, rows)
    hall_rows = _hall_rows(rows_of_rooms, spec, kind, rng)
    candidates: list[tuple[str, tuple[float, float, float, float]]] = []
    for index, row in enumerate(rows_of_rooms):
        candidates += _draw_row(sketch, row, spec, rng, hall=index in hall_rows, prefix=f"r{index + 1}-")
    candidates += _corridor_ends(spines, cross, cols, rows)
    _draw_exits(sketch, candidates, spec, rng)
    plan = sketch.finish(f"{kind.value}-{seed}")
    validate(plan)
    problems = check(plan)
    if problems:
        raise FloorplanError(f"generated floor {plan.name}: {problems[0].detail}")
    return plan


def _cells(metres: float) -> int:
    return int(round(metres / RESOLUTION))


def _world(line: int) -> float:
    """World coordinate of grid line ``line``'s wall centre (the centre of cell ``line``)."""
    return (line + 0.5) * RESOLUTION


def _spines(spec: KindSpec, rows: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """The east-west corridors as (south wall line, north wall line) pairs."""
    widths = [_cells(rng.uniform(*spec.corridor)) + 1 for _ in range(spec.spines)]
    if spec.spines == 1:
        south = int(round(rng.uniform(*spec.deep_south) * (rows - widths[0])))
        return [(south, south + widths[0])]
    third = (rows - sum(widths)) / 3
    first = int(round(third * rng.uniform(0.85, 1.1)))
    second = int(round(first + widths[0] + third * rng.uniform(0.9, 1.15)))
    return [(first, first + widths[0]), (second, second + widths[1])]


def _cross(spec: KindSpec, cols: int, rng: np.random.Generator) -> tuple[int, int]:
    """The north-south corridor as (west wall line, east wall line)."""
    width = _cells(rng.uniform(*spec.corridor)) + 1
    west = int(round(rng.uniform(0.35, 0.65) * (cols - width)))
    return west, west + width


def _rows(spines: list[tuple[int, int]], cross: tuple[int, int] | None, cols: int, rows: int) -> list[_Row]:
    """The rows of rooms: the bands between outer walls and corridors, split by the cross corridor; a
    band between two corridors is split in two rows facing each."""
    top = rows - 1
    spans = [(0, cols - 1)] if cross is None else [(0, cross[0]), (cross[1], cols - 1)]
    bands: list[tuple[int, int, int, bool, bool]] = [(0, spines[0][0], spines[0][0], True, False)]
    for (_, north), (south, _) in zip(spines, spines[1:]):
        middle = (north + south) // 2
        bands += [(north, middle, north, False, False), (middle, south, south, False, False)]
    bands.append((spines[-1][1], top, spines[-1][1], False, True))
    return [_Row(x0, x1, y0, y1, door, is_south, is_north)
            for y0, y1, door, is_south, is_north in bands for x0, x1 in spans]


def _hall_rows(rows: list[_Row], spec: KindSpec, kind: FloorKind, rng: np.random.Generator) -> set[int]:
    """Which rows get an open hall: the deepest (the hall kind's deep band), else random outer rows."""
    outer = [i for i, row in enumerate(rows) if row.touches_south or row.touches_north]
    if kind is FloorKind.HALL:
        depth = max(rows[i].y1 - rows[i].y0 for i in outer)
        outer = [i for i in outer if rows[i].y1 - rows[i].y0 == depth]
    wide = [i for i in outer if (rows[i].x1 - rows[i].x0) * RESOLUTION >= spec.hall[0] + 1]
    return set(rng.choice(wide, size=min(spec.halls, len(wide)), replace=False).tolist()) if wide else set()


def _draw_row(sketch: Sketch, row: _Row, spec: KindSpec, rng: np.random.Generator, *, hall: bool,
              prefix: str) -> list[tuple[str, tuple[float, float, float, float]]]:
    """Walls, dividing walls and doors of one row; returns the exit candidates on a hall's outer wall."""
    x0, x1, y0, y1 = (_world(v) for v in (row.x0, row.x1, row.y0, row.y1))
    sketch.outline(x0 - RESOLUTION / 2, y0 - RESOLUTION / 2, x1 + RESOLUTION / 2, y1 + RESOLUTION / 2)
    edges = _room_edges(row, spec, rng, hall=hall)
    door_y = _world(row.door_y)
    candidates = []
    for k in range(len(edges) - 1):
        if k:
            sketch.wall(_world(edges[k]), y0, _world(edges[k]), y1)
        a, b = _world(edges[k]), _world(edges[k + 1])
        is_hall = hall and k == _hall_index(edges)
        doors = [a + (b - a) / 3, a + 2 * (b - a) / 3] if is_hall else [rng.uniform(a + 1.3, b - 1.3)]
        for d, centre in enumerate(doors):
            sketch.door(f"{prefix}{k + 1}{'ab'[d] if is_hall else ''}", _snap_edge(centre), door_y, along="x",
                        width=DOOR_WIDTH)
        if is_hall:
            candidates += _hall_exits(row, a, b, y0, y1, east=sketch.plan.size_m[0], name=f"{prefix}{k + 1}")
    return candidates


def _room_edges(row: _Row, spec: KindSpec, rng: np.random.Generator, *, hall: bool) -> list[int]:
    """Grid lines of the row's dividing walls (including both ends): rooms of random widths, one hall."""
    length = (row.x1 - row.x0) * RESOLUTION
    widths: list[float] = []
    if hall:
        widths.append(min(rng.uniform(*spec.hall), length))
    while sum(widths) < length:
        widths.append(rng.uniform(*spec.room))
    if len(widths) > 1 and length - sum(widths[:-1]) < MIN_ROOM_WIDTH:
        widths.pop()  # the remainder joins the last room
    widths = widths[:1] + list(rng.permutation(widths[1:])) if hall else widths
    if hall and rng.random() < 0.5:
        widths = widths[1:] + widths[:1]  # the hall at the east end
    cuts = np.cumsum(widths[:-1]) / RESOLUTION + row.x0
    return [row.x0, *(int(round(c)) for c in cuts), row.x1]


def _hall_index(edges: list[int]) -> int:
    """The hall is the widest room of its row."""
    return int(np.argmax(np.diff(edges)))


def _hall_exits(row: _Row, a: float, b: float, y0: float, y1: float, *, east: float, name: str
                ) -> list[tuple[str, tuple[float, float, float, float]]]:
    """Exit candidates on the hall's outer walls (the south or north wall, and a west or east end wall;
    ``east`` is the building's east edge)."""
    half, mid_x, mid_y = 1.0, _snap_edge((a + b) / 2), _snap_edge((y0 + y1) / 2)
    found = []
    if row.touches_south:
        found.append((f"{name}-S", (mid_x - half, 0.0, mid_x + half, RESOLUTION)))
    if row.touches_north:
        found.append((f"{name}-N", (mid_x - half, y1 - RESOLUTION / 2, mid_x + half, y1 + RESOLUTION / 2)))
    if abs(a - _world(0)) < 1e-9:
        found.append((f"{name}-W", (0.0, mid_y - half, RESOLUTION, mid_y + half)))
    if abs(b - (east - RESOLUTION / 2)) < 1e-9:
        found.append((f"{name}-E", (east - RESOLUTION, mid_y - half, east, mid_y + half)))
    return found


def _corridor_ends(spines: list[tuple[int, int]], cross: tuple[int, int] | None, cols: int, rows: int
                   ) -> list[tuple[str, tuple[float, float, float, float]]]:
    """Exit candidates where corridors meet the outer wall: (name, rect)."""
    east, north = cols * RESOLUTION, rows * RESOLUTION
    found = []
    for index, (south, top) in enumerate(spines):
        lo, hi = _world(south) + RESOLUTION / 2, _world(top) - RESOLUTION / 2
        found += [(f"W{index + 1}", (0.0, lo, RESOLUTION, hi)), (f"E{index + 1}", (east - RESOLUTION, lo, east, hi))]
    if cross is not None:
        lo, hi = _world(cross[0]) + RESOLUTION / 2, _world(cross[1]) - RESOLUTION / 2
        found += [("S", (lo, 0.0, hi, RESOLUTION)), ("N", (lo, north - RESOLUTION, hi, north))]
    return found


def _draw_exits(sketch: Sketch, candidates: list[tuple[str, tuple[float, float, float, float]]], spec: KindSpec,
                rng: np.random.Generator) -> None:
    """Open ``spec.exits`` of the candidates: always one corridor end, the others at random."""
    count = int(rng.integers(spec.exits[0], spec.exits[1] + 1))
    corridor = [i for i, (name, _) in enumerate(candidates) if not name.startswith("r")]
    first = int(rng.choice(corridor))
    others = [i for i in rng.permutation(len(candidates)) if i != first]
    for index in [first, *others][:count]:
        name, (x0, y0, x1, y1) = candidates[index]
        sketch.exit(name, x0, y0, x1, y1)


def _snap_edge(value: float) -> float:
    """The nearest cell boundary, so a door of whole-cell width covers exactly its cells."""
    return round(value / RESOLUTION) * RESOLUTION
