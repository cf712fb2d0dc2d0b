"""Procedural surface colours at ray hit points: painted plaster walls with scuffs, skirting
boards, dado rails and door frames; tiled floors; suspended ceilings with light panels.

Everything is a function of the hit point's surface coordinates and the surface's
seed (see :mod:`synth.noise`), so the same point looks the same from any view,
and no two places look alike. Details finer than the pixel footprint fade out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from evac.core.geometry import cell_of
from evac.synth.building import Building, SurfaceKind
from evac.synth.materials import ROOM_STRIDE, Materials, RoomColour, SharedColour
from evac.synth.noise import (OCTAVE_SALT, edge_coverage, fractal, hash_at, octave_angle, octave_at, octave_fade,
                         value_at)

SKIRTING_HEIGHT = 0.1
FRAME_WIDTH = 0.08
SCUFF_CELL = 0.05
SPECK_CELL = 0.05
SPECK_DENSITY = 0.08
CEILING_TILE = 0.6
SKY_TOP, SKY_HORIZON = np.array([0.70, 0.80, 0.93], np.float32), np.array([0.93, 0.94, 0.95], np.float32)


@dataclass(frozen=True)
class Hits:
    """Ray hits to colour (all arrays C-contiguous: the compiled painters index them directly).

    Attributes:
        point: (n, 3) float32 world points.
        surface: (n,) int32 surface ids.
        footprint: (n,) float32 size of the pixel on the surface (m).
    """

    point: np.ndarray
    surface: np.ndarray
    footprint: np.ndarray


@dataclass
class Paint:
    """Per-point result of a painter: a blend of two palette colours, scaled by a tone.

    Colour = (palette[base] * (1 - alpha) + palette[over] * alpha) * tone. ``u`` is the
    along-wall surface coordinate on walls (0 elsewhere), kept for the wall items.
    """

    base: np.ndarray
    over: np.ndarray
    alpha: np.ndarray
    tone: np.ndarray
    u: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "Paint":
        return cls(np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.ones(n, np.float32),
                   np.zeros(n, np.float32))

    def colour(self, palette: np.ndarray) -> np.ndarray:
        """The (n, 3) float32 colours."""
        out = np.empty((len(self.base), 3), dtype=np.float32)
        _blend(palette, self.base, self.over, self.alpha, self.tone, out)
        return out


@numba.njit(cache=True)
def _blend(palette, base, over, alpha, tone, out):  # pragma: no cover - compiled
    for i in range(base.shape[0]):
        a = alpha[i]
        for c in range(3):
            out[i, c] = (palette[base[i], c] * (1 - a) + palette[over[i], c] * a) * tone[i]


def shade(building: Building, materials: Materials, hits: Hits) -> Paint:
    """Paint of every hit."""
    paint = Paint.empty(len(hits.surface))
    kind = building.kind[hits.surface]
    for which, painter in ((SurfaceKind.WALL, _wall), (SurfaceKind.FLOOR, _floor),
                           (SurfaceKind.CEILING, _ceiling), (SurfaceKind.JAMB, _frame),
                           (SurfaceKind.LINTEL, _frame)):
        index = np.flatnonzero(kind == which)
        if len(index):
            painter(building, materials, hits, index, paint)
    return paint


def sky(direction_z: np.ndarray) -> np.ndarray:
    """Daylight seen through exits for rays with vertical component ``direction_z``."""
    t = np.clip(direction_z, 0.0, 1.0)[:, None]
    return SKY_HORIZON + (SKY_TOP - SKY_HORIZON) * t


def _frame(building: Building, materials: Materials, hits: Hits, index: np.ndarray, paint: Paint) -> None:
    """Door jambs and lintel undersides: painted wood with a faint grain."""
    p = hits.point[index]
    grain = fractal(p[:, 0] + p[:, 1], p[:, 2] + p[:, 0] - p[:, 1], building.seed[hits.surface[index]],
                    hits.footprint[index], ((0.02, 0.05), (0.004, 0.04)), aspect=8.0)
    paint.base[index] = materials.shared(SharedColour.FRAME)
    paint.over[index] = 0
    paint.alpha[index] = 0.0
    paint.tone[index] = 0.88 + grain


def _wall(building: Building, materials: Materials, hits: Hits, index: np.ndarray, paint: Paint) -> None:
    """Painted plaster: room paint, optional dado, grain and mottling, scuffs, skirting, door frames."""
    b = building
    _paint_walls(index, hits.point, hits.surface, hits.footprint,
                 b.u_axis, b.normal, b.seed, b.room, b.door_lo, b.door_hi, b.u_lo, b.u_hi, b.z_lo,
                 materials.dado_height, b.config.door_height, b.config.wall_height, ROOM_STRIDE,
                 int(RoomColour.PAINT), int(RoomColour.DADO), int(RoomColour.RAIL),
                 materials.shared(SharedColour.FRAME), materials.shared(SharedColour.SKIRTING),
                 paint.base, paint.over, paint.alpha, paint.tone, paint.u)


@numba.njit(cache=True, inline="always")
def _speck(u, v, seed, footprint):
    """Coverage of sparse small marks (nail holes, pen dots, chips): about one per 3 dm^2."""
    ix, iy = int(np.floor(u / SPECK_CELL)), int(np.floor(v / SPECK_CELL))
    if hash_at(ix, iy, seed + 31) > SPECK_DENSITY:
        return 0.0
    cx = (ix + 0.2 + 0.6 * hash_at(ix, iy, seed + 32)) * SPECK_CELL
    cy = (iy + 0.2 + 0.6 * hash_at(ix, iy, seed + 33)) * SPECK_CELL
    radius = 0.002 + 0.005 * hash_at(ix, iy, seed + 34)
    return edge_coverage(np.hypot(u - cx, v - cy), radius, footprint) * min(radius / max(footprint, 1e-4), 1.0)


@numba.njit(cache=True)
def _paint_walls(index, p, surface, footprint, u_axis, normal, seed, room_of, door_lo, door_hi, u_lo, u_hi, z_lo,
                 dado_height, door_height, wall_height, stride, paint_entry, dado_entry, rail_entry,
                 frame_colour, skirting_colour, base, over, alpha, tone, u_out):  # pragma: no cover
    """Per wall point: palette blend and tone (see _wall)."""
    turn_c, turn_s = np.cos(octave_angle(0)), np.sin(octave_angle(0))
    for i in index:
        s, w, v = surface[i], footprint[i], p[i, 2]
        u = p[i, 0] * u_axis[s, 0] + p[i, 1] * u_axis[s, 1]
        room = room_of[s] + 1
        dado = dado_height[room]
        base[i] = stride * room + (dado_entry if v < dado else paint_entry)
        # one mid-scale noise serves as plaster mottling and, thresholded, as scuff marks
        mid = value_at(u * (1.0 / SCUFF_CELL), v * (2.0 / SCUFF_CELL), np.int64(seed[s]))
        shade = (1.0 + 0.05 * octave_fade(w, SCUFF_CELL) * (2 * mid - 1)
                 + octave_at(u, v, np.int64(seed[s]), w, 0.01, 1.0, 0.06, turn_c, turn_s))
        low = min(max(1.3 - v / 1.1, 0.35), 1.0)
        shade *= 1.0 - 0.3 * min(max((mid * low - 0.7) * 9.0, 0.0), 1.0)
        shade *= 1.0 - 0.45 * _speck(u, v, np.int64(seed[s]), w)
        rail = edge_coverage(abs(v - dado), 0.012, w) if dado > 0 else 0.0
        skirting = edge_coverage(v, SKIRTING_HEIGHT, w)
        frame = 0.0  # strips beside openings, and along the bottom of lintels
        if v < door_height + FRAME_WIDTH:
            if door_lo[s]:
                frame = edge_coverage(u - u_lo[s], FRAME_WIDTH, w)
            if door_hi[s]:
                frame = max(frame, edge_coverage(u_hi[s] - u, FRAME_WIDTH, w))
        if z_lo[s] > 0:
            frame = max(frame, edge_coverage(v - z_lo[s], FRAME_WIDTH, w))
        over[i] = frame_colour if frame > 0 else (skirting_colour if skirting > 0 else stride * room + rail_entry)
        alpha[i] = max(rail, skirting, frame)
        # light: by orientation, darker into the floor, the ceiling and (not door) corners
        facing = 0.86 + 0.14 * (0.6 * normal[s, 0] + 0.8 * normal[s, 1])
        corner = min(9.0 if door_lo[s] else u - u_lo[s], 9.0 if door_hi[s] else u_hi[s] - u)
        occlusion = (1.0 - 0.16 * np.exp(-v / 0.12) - 0.12 * np.exp((v - wall_height) / 0.15)
                     - 0.12 * np.exp(-max(corner, 0.0) / 0.18))
        tone[i] = shade * facing * occlusion * (0.93 + 0.07 * v / wall_height)
        u_out[i] = u


def _floor(building: Building, materials: Materials, hits: Hits, index: np.ndarray, paint: Paint) -> None:
    """Tiles with per-tile tone, grout lines, terrazzo flecks and wear; paving outside."""
    plan = building.plan
    _paint_floor(index, hits.point, hits.footprint, int(building.seed[hits.surface[index[0]]]),
                 building.room_of_cell, plan.free, plan.origin[0], plan.origin[1], plan.resolution,
                 materials.tile, ROOM_STRIDE, int(RoomColour.FLOOR), int(RoomColour.GROUT),
                 materials.shared(SharedColour.PAVING), _TURNS, paint.base, paint.over, paint.alpha, paint.tone)


def _ceiling(building: Building, materials: Materials, hits: Hits, index: np.ndarray, paint: Paint) -> None:
    """Suspended ceiling: fissured mineral tiles on a T-bar grid, some tiles light panels."""
    plan = building.plan
    _paint_ceiling(index, hits.point, hits.footprint, int(building.seed[hits.surface[index[0]]]),
                   building.room_of_cell, plan.origin[0], plan.origin[1], plan.resolution, materials.light_offset,
                   materials.shared(SharedColour.CEILING), materials.shared(SharedColour.LIGHT),
                   materials.shared(SharedColour.T_BAR), _TURNS, paint.base, paint.over, paint.alpha, paint.tone)


_TURNS = np.array([[np.cos(octave_angle(k)), np.sin(octave_angle(k))] for k in range(2)])
"""Turns of the first two isotropic octaves (see :func:`synth.noise.fractal`)."""


@numba.njit(cache=True, inline="always")
def _grid_room(x, y, room_of_cell, x0, y0, resolution):
    """(room index = label + 1, row, col) under a world point; (0, -1, -1) off the map."""
    rows, cols = room_of_cell.shape
    row, col = cell_of(x, y, x0, y0, resolution, rows)
    if row < 0 or row >= rows or col < 0 or col >= cols:
        return 0, -1, -1
    return room_of_cell[row, col] + 1, row, col


@numba.njit(cache=True, inline="always")
def _detail(x, y, seed, w, fine, fine_amplitude, finer, finer_amplitude, turns):
    """Two isotropic octaves, as :func:`synth.noise.fractal` sums them."""
    return (octave_at(x, y, seed, w, fine, 1.0, fine_amplitude, turns[0, 0], turns[0, 1])
            + octave_at(x, y, seed + OCTAVE_SALT, w, finer, 1.0, finer_amplitude, turns[1, 0], turns[1, 1]))


@numba.njit(cache=True)
def _paint_floor(index, p, footprint, seed, room_of_cell, free, x0, y0, resolution, tile, stride, floor_entry,
                 grout_entry, paving, turns, base, over, alpha, tone):  # pragma: no cover - compiled
    for i in index:
        x, y, w = p[i, 0], p[i, 1], footprint[i]
        room, row, col = _grid_room(x, y, room_of_cell, x0, y0, resolution)
        flecks = _detail(x, y, seed, w, 0.03, 0.07, 0.008, 0.12, turns)
        if room == 0 and (row < 0 or not free[row, col]):  # outside the building: paving
            base[i], over[i], alpha[i], tone[i] = paving, paving, 0.0, 1.0 + flecks
            continue
        size = tile[room]
        gx, gy = x / size, y / size
        ix, iy = np.floor(gx), np.floor(gy)
        edge = min(gx - ix, 1 - gx + ix, gy - iy, 1 - gy + iy) * size
        base[i] = stride * room + floor_entry
        over[i] = stride * room + grout_entry
        alpha[i] = edge_coverage(edge, 0.003, w)
        tone[i] = 1.0 + 0.16 * (2 * hash_at(int(ix), int(iy), seed + room) - 1) + flecks


@numba.njit(cache=True)
def _paint_ceiling(index, p, footprint, seed, room_of_cell, x0, y0, resolution, light_offset, tile_colour,
                   light_colour, bar_colour, turns, base, over, alpha, tone):  # pragma: no cover - compiled
    for i in index:
        x, y, w = p[i, 0], p[i, 1], footprint[i]
        room, _, _ = _grid_room(x, y, room_of_cell, x0, y0, resolution)
        gx, gy = x / CEILING_TILE, y / CEILING_TILE
        ix, iy = int(np.floor(gx)), int(np.floor(gy))
        fx, fy = gx - ix, gy - iy
        over[i] = bar_colour
        alpha[i] = edge_coverage(min(fx, 1 - fx, fy, 1 - fy) * CEILING_TILE, 0.012, w)
        if room > 0 and (ix + light_offset[room, 0]) % 3 == 0 and (iy + light_offset[room, 1]) % 4 == 0:
            louvre = edge_coverage(abs((fx * 4) % 1 - 0.5) * (CEILING_TILE / 4), 0.004, w)
            base[i], tone[i] = light_colour, 1.0 - 0.25 * louvre
        else:
            base[i] = tile_colour
            tone[i] = 1.0 + 0.05 * (2 * hash_at(ix, iy, seed) - 1) + _detail(x, y, seed, w, 0.04, 0.04, 0.01, 0.09,
                                                                             turns)
