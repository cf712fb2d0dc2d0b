"""The 3D building of a floorplan: walls extruded from occupied cells, floor, ceiling, lintels.

Every wall cell side that faces a free cell becomes a vertical face; neighbouring
faces on the same line and facing the same room merge into one rectangular
*surface* (a wall run). Doors and exits (the floorplan's ``doors:`` and
``exits:`` regions) are openings: the wall above them from ``door_height`` up
is a lintel. Each surface carries what texturing needs: its kind, normal, the
room it faces, a seed, and its extent in surface coordinates ``(u, v)`` where
``u`` runs along the wall (to the right for a viewer facing it) and ``v = z``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from matplotlib.path import Path as PolygonPath
from scipy import ndimage

from evac.floorplan.model import Floorplan, room_labels
from evac.synth.noise import hash_u32


class SurfaceKind(IntEnum):
    """What a surface is; decides its texture."""

    WALL = 0
    JAMB = 1  # the wall's thickness inside a door opening
    LINTEL = 2  # the underside of the wall above an opening
    FLOOR = 3
    CEILING = 4


@dataclass(frozen=True, kw_only=True)
class BuildingConfig:
    """Heights of the extruded building.

    Attributes:
        wall_height: wall and ceiling height (m).
        door_height: height of the lintel over doors and exits (m).
    """

    wall_height: float = 2.8
    door_height: float = 2.1


OUTSIDE_GROUND = 40.0
"""How far the ground plane extends beyond the map (m)."""

# Four horizontal directions: grid step (drow, dcol) to the free neighbour and the outward normal.
_SIDES = (((0, 1), (1.0, 0.0)), ((0, -1), (-1.0, 0.0)), ((-1, 0), (0.0, 1.0)), ((1, 0), (0.0, -1.0)))


@dataclass(frozen=True, eq=False)
class Building:
    """Triangle mesh plus a per-surface table (arrays indexed by surface id).

    Attributes:
        plan: the floorplan it was built from.
        config: heights.
        vertices: (V, 3) float32 world points.
        triangles: (T, 3) int32 vertex indices.
        tri_surface: (T,) int32 surface id of each triangle.
        kind: (S,) SurfaceKind values.
        normal: (S, 3) float32 unit normals pointing into the free space.
        u_axis: (S, 3) float32; ``u = dot(p, u_axis)`` on vertical surfaces.
        room: (S,) int32 room label the surface faces (-1: a door opening).
        seed: (S,) uint32 texture seed of the surface's plane.
        u_lo, u_hi, z_lo, z_hi: (S,) float32 extent of the surface.
        door_lo, door_hi: (S,) bool, an opening lies just beyond ``u_lo`` / ``u_hi``.
        room_of_cell: (rows, cols) int32 room label per cell (-1 walls and openings).
        opening_cells: (rows, cols) bool, free cells of doors and exits.
    """

    plan: Floorplan
    config: BuildingConfig
    vertices: np.ndarray
    triangles: np.ndarray
    tri_surface: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    u_axis: np.ndarray
    room: np.ndarray
    seed: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    z_lo: np.ndarray
    z_hi: np.ndarray
    door_lo: np.ndarray
    door_hi: np.ndarray
    room_of_cell: np.ndarray
    opening_cells: np.ndarray

    @property
    def surfaces(self) -> int:
        """Number of surfaces."""
        return len(self.kind)


@dataclass
class _Faces:
    """Unit faces (one cell side each) before merging, as parallel lists of arrays."""

    side: list[np.ndarray]
    line: list[np.ndarray]
    along: list[np.ndarray]
    room: list[np.ndarray]
    kind: list[np.ndarray]
    lintel: list[np.ndarray]

    def add(self, side: int, line, along, room, kind, lintel: bool) -> None:
        for key, value in (("side", np.full(len(line), side)), ("line", line), ("along", along),
                           ("room", room), ("kind", kind), ("lintel", np.full(len(line), lintel))):
            getattr(self, key).append(np.asarray(value))

    def stacked(self) -> dict[str, np.ndarray]:
        return {key: np.concatenate(getattr(self, key)) for key in
                ("side", "line", "along", "room", "kind", "lintel")}


def opening_mask(plan: Floorplan) -> np.ndarray:
    """Free cells whose centre lies in a door or exit region (edges inclusive, as the sketch draws)."""
    rows, cols = plan.shape
    centres = plan.cell_to_world(*np.mgrid[0:rows, 0:cols]).reshape(-1, 2)
    mask = np.zeros(rows * cols, dtype=bool)
    tolerance = 1e-6
    for region in [*plan.doors, *plan.exits]:
        x0, y0, x1, y1 = region.bounds
        inside = ((centres[:, 0] >= x0 - tolerance) & (centres[:, 0] <= x1 + tolerance)
                  & (centres[:, 1] >= y0 - tolerance) & (centres[:, 1] <= y1 + tolerance))
        edges = np.roll(region.polygon, -1, axis=0) - region.polygon
        if len(region.polygon) != 4 or not np.isclose(edges, 0.0).any(axis=1).all():
            inside &= PolygonPath(region.polygon).contains_points(centres, radius=tolerance)
        mask |= inside
    return mask.reshape(rows, cols) & plan.free


def corridor_rooms(building: Building) -> set[int]:
    """Room labels that reach an exit: the corridors (and halls) people leave through."""
    near_exit = ndimage.binary_dilation(building.plan.exit_mask() >= 0, iterations=2)
    rooms = building.room_of_cell
    return {int(r) for r in np.unique(rooms[near_exit & (rooms >= 0)])}


def build_building(plan: Floorplan, *, config: BuildingConfig = BuildingConfig(), seed: int = 0) -> Building:
    """Extrude a floorplan into a textured-surface building.

    Arguments:
        plan: the floorplan.
        config: wall and door heights.
        seed: texture seed (same floor and seed -> same building).
    """
    openings = opening_mask(plan)
    rooms = room_labels(plan, openings)
    faces = _unit_faces(plan.free, openings, rooms)
    surfaces = _merge_runs(faces)
    return _assemble(plan, config, surfaces, openings, rooms, seed)


def _unit_faces(free: np.ndarray, openings: np.ndarray, rooms: np.ndarray) -> _Faces:
    """Every wall-cell side and lintel side that faces a free cell."""
    rows, cols = free.shape
    pad_free = np.pad(free, 1, constant_values=False)
    pad_open = np.pad(openings, 1, constant_values=False)
    pad_room = np.pad(rooms, 1, constant_values=-1)
    inside = np.pad(np.ones_like(free), 1, constant_values=False)
    faces = _Faces([], [], [], [], [], [])
    for side, ((dr, dc), _) in enumerate(_SIDES):
        nb = (slice(1 + dr, 1 + dr + rows), slice(1 + dc, 1 + dc + cols))
        nb_free, nb_open, nb_room = pad_free[nb] & inside[nb], pad_open[nb], pad_room[nb]
        for lintel, source in ((False, ~free), (True, openings)):
            mask = source & nb_free & (~nb_open if lintel else True)
            r, c = np.nonzero(mask)
            kind = np.where(nb_open[r, c], SurfaceKind.JAMB, SurfaceKind.WALL)
            line, along = (c, r) if dc else (r, c)
            faces.add(side, line, along, nb_room[r, c], kind, lintel)
    return faces


def _merge_runs(faces: _Faces) -> dict[str, np.ndarray]:
    """Merge unit faces into runs: same side, line, kind, room, lintel flag and consecutive cells."""
    f = faces.stacked()
    order = np.lexsort((f["along"], f["room"], f["kind"], f["lintel"], f["line"], f["side"]))
    f = {k: v[order] for k, v in f.items()}
    keys = np.stack([f["side"], f["line"], f["kind"], f["room"], f["lintel"]], axis=1)
    new = np.ones(len(order), dtype=bool)
    new[1:] = (keys[1:] != keys[:-1]).any(axis=1) | (f["along"][1:] != f["along"][:-1] + 1)
    run = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    out = {k: v[starts] for k, v in f.items() if k != "along"}
    out["along_lo"] = f["along"][starts]
    out["along_hi"] = np.maximum.reduceat(f["along"], starts)
    out["count"] = np.bincount(run)
    return out


def _run_ends(plan: Floorplan, runs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World (x, y) of both ends of each run's bottom edge, and each run's grid step to its free side.

    Returns:
        (a, b, step): (n, 2) ends at ``along_lo`` and past ``along_hi``; (n, 2) drow, dcol.
    """
    step = np.array([s[0] for s in _SIDES])[runs["side"]]
    horizontal = step[:, 1] != 0  # faces normal to x: the line is a column boundary
    line, lo, hi = runs["line"], runs["along_lo"], runs["along_hi"]
    col_line, row_line = line + (step[:, 1] > 0), line + (step[:, 0] > 0)
    a = plan.cell_corner(np.where(horizontal, lo, row_line) - 1, np.where(horizontal, col_line, lo))
    b = plan.cell_corner(np.where(horizontal, hi + 1, row_line) - 1, np.where(horizontal, col_line, hi + 1))
    return a, b, step


def _flat_quads(plan: Floorplan, config: BuildingConfig, openings: np.ndarray) -> np.ndarray:
    """Lintel undersides (one per opening cell), then the floor (reaching outside) and the ceiling."""
    under = _cell_quads(plan, np.argwhere(openings), config.door_height)
    xmin, xmax, ymin, ymax = plan.extent
    slab = lambda z, m: np.array([[[xmin - m, ymin - m, z], [xmax + m, ymin - m, z],
                                   [xmax + m, ymax + m, z], [xmin - m, ymax + m, z]]])
    return np.concatenate([under, slab(0.0, OUTSIDE_GROUND), slab(config.wall_height, 0.0)])


def _mesh(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, triangles (two per quad) and the quad (surface) of each triangle."""
    base = 4 * np.arange(len(quads))[:, None]
    triangles = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]]).astype(np.int32)
    tri_surface = np.concatenate([np.arange(len(quads))] * 2).astype(np.int32)
    return quads.reshape(-1, 3).astype(np.float32), triangles, tri_surface


def _assemble(plan: Floorplan, config: BuildingConfig, runs: dict[str, np.ndarray],
              openings: np.ndarray, rooms: np.ndarray, seed: int) -> Building:
    """Wall runs plus lintel undersides, floor and ceiling as one mesh with its surface table."""
    a, b, step = _run_ends(plan, runs)
    normal = np.column_stack([np.array([s[1] for s in _SIDES])[runs["side"]], np.zeros(len(a))])
    u_axis = np.cross(-normal, [0.0, 0.0, 1.0])
    u_a, u_b = np.einsum("ij,ij->i", a, u_axis[:, :2]), np.einsum("ij,ij->i", b, u_axis[:, :2])
    z_lo = np.where(runs["lintel"], config.door_height, 0.0)
    z_hi = np.full(len(a), config.wall_height)
    door_a, door_b = _openings_beyond(plan, openings, runs, step)
    walls = np.stack([np.column_stack([a, z_lo]), np.column_stack([b, z_lo]),
                      np.column_stack([b, z_hi]), np.column_stack([a, z_hi])], axis=1)
    flat = _flat_quads(plan, config, openings)
    extra = len(flat)  # the lintel undersides, the floor and the ceiling
    vertices, triangles, tri_surface = _mesh(np.concatenate([walls, flat]))
    kinds = np.concatenate([runs["kind"], np.full(extra - 2, SurfaceKind.LINTEL),
                            [SurfaceKind.FLOOR, SurfaceKind.CEILING]]).astype(np.int8)
    normals = np.concatenate([normal, np.tile([0.0, 0.0, -1.0], (extra - 2, 1)), [[0, 0, 1.0], [0, 0, -1.0]]])
    plane = hash_u32(runs["side"] * 1_000_003 + runs["line"], 17, seed)  # one seed per wall plane
    pad = lambda values, fill: np.concatenate([values, np.full(extra, fill, dtype=np.asarray(values).dtype)])
    return Building(
        plan=plan, config=config, vertices=vertices, triangles=triangles, tri_surface=tri_surface,
        kind=kinds, normal=normals.astype(np.float32),
        u_axis=np.concatenate([u_axis, np.tile([1.0, 0.0, 0.0], (extra, 1))]).astype(np.float32),
        room=pad(runs["room"].astype(np.int32), -1),
        seed=np.concatenate([plane, hash_u32(np.arange(extra) + 7, 99991, seed)]).astype(np.uint32),
        u_lo=pad(np.minimum(u_a, u_b).astype(np.float32), 0.0),
        u_hi=pad(np.maximum(u_a, u_b).astype(np.float32), 0.0),
        z_lo=pad(z_lo.astype(np.float32), 0.0), z_hi=pad(z_hi.astype(np.float32), 0.0),
        door_lo=pad(np.where(u_a <= u_b, door_a, door_b), False),
        door_hi=pad(np.where(u_a <= u_b, door_b, door_a), False),
        room_of_cell=rooms, opening_cells=openings,
    )


def _openings_beyond(plan: Floorplan, openings: np.ndarray, runs: dict[str, np.ndarray],
                     step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether the cell just past each end of a run (along its line) is part of an opening."""
    rows, cols = plan.shape
    horizontal = step[:, 1] != 0
    lo, hi, line = runs["along_lo"] - 1, runs["along_hi"] + 1, runs["line"]

    def is_open(along: np.ndarray) -> np.ndarray:
        r = np.where(horizontal, along, line)
        c = np.where(horizontal, line, along)
        # The free-side neighbour of the wall cell past the end: part of the doorway too.
        ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        out = np.zeros(len(along), dtype=bool)
        out[ok] = openings[r[ok], c[ok]]
        rn, cn = r + step[:, 0], c + step[:, 1]
        ok_n = (rn >= 0) & (rn < rows) & (cn >= 0) & (cn < cols)
        out[ok_n] |= openings[rn[ok_n], cn[ok_n]]
        return out

    return is_open(lo), is_open(hi)


def _cell_quads(plan: Floorplan, cells: np.ndarray, z: float) -> np.ndarray:
    """Horizontal unit quads (n, 4, 3) over grid cells at height ``z``."""
    if len(cells) == 0:
        return np.zeros((0, 4, 3))
    centre = plan.cell_to_world(cells[:, 0], cells[:, 1])
    h = plan.resolution / 2
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    xy = centre[:, None, :] + corners[None]
    return np.concatenate([xy, np.full((len(cells), 4, 1), z)], axis=2)
