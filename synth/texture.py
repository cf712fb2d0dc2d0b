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

from synth.building import Building, SurfaceKind
from synth.materials import Materials, RoomColour, SharedColour
from synth.noise import footprint_fade, fractal, hash_unit, line_coverage, value_noise

SKIRTING_HEIGHT = 0.1
FRAME_WIDTH = 0.08
SCUFF_CELL = 0.05
CEILING_TILE = 0.6
SKY_TOP, SKY_HORIZON = np.array([0.70, 0.80, 0.93], np.float32), np.array([0.93, 0.94, 0.95], np.float32)


@dataclass(frozen=True)
class Hits:
    """Ray hits to colour.

    Attributes:
        point: (n, 3) float32 world points.
        surface: (n,) int32 surface ids.
        footprint: (n,) float32 size of the pixel on the surface (m).
    """

    point: np.ndarray
    surface: np.ndarray
    footprint: np.ndarray

    def subset(self, index: np.ndarray) -> "Hits":
        return Hits(self.point[index], self.surface[index], self.footprint[index])


def signed(noise: np.ndarray) -> np.ndarray:
    """Map noise in [0, 1) to [-1, 1)."""
    return 2.0 * noise - 1.0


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
    u: np.ndarray | None = None

    @classmethod
    def empty(cls, n: int) -> "Paint":
        return cls(np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.ones(n, np.float32),
                   np.zeros(n, np.float32))

    def put(self, index: np.ndarray, part: "Paint") -> None:
        if part.u is not None:
            self.u[index] = part.u
        for key in ("base", "over", "alpha", "tone"):
            getattr(self, key)[index] = getattr(part, key)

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
            paint.put(index, painter(building, materials, hits.subset(index)))
    return paint


def sky(direction_z: np.ndarray) -> np.ndarray:
    """Daylight seen through exits for rays with vertical component ``direction_z``."""
    t = np.clip(direction_z, 0.0, 1.0)[:, None]
    return SKY_HORIZON + (SKY_TOP - SKY_HORIZON) * t


def _frame(building: Building, materials: Materials, hits: Hits) -> Paint:
    """Door jambs and lintel undersides: painted wood with a faint grain."""
    p = hits.point
    seed = building.seed[hits.surface]
    grain = fractal(p[:, 0] + p[:, 1], p[:, 2] + p[:, 0] - p[:, 1], seed, hits.footprint,
                    ((0.02, 0.05), (0.004, 0.04)), aspect=8.0)
    n = len(p)
    return Paint(np.full(n, materials.shared(SharedColour.FRAME), np.int32), np.zeros(n, np.int32),
                 np.zeros(n, np.float32), 0.88 + grain)


def _wall(building: Building, materials: Materials, hits: Hits) -> Paint:
    """Painted plaster: room paint, optional dado, grain and mottling, scuffs, skirting, door frames."""
    p, s, w = hits.point, hits.surface, hits.footprint
    u = p[:, 0] * building.u_axis[s, 0] + p[:, 1] * building.u_axis[s, 1]
    v = p[:, 2]
    seed = building.seed[s]
    room = building.room[s] + 1
    dado_h = materials.dado_height[room]
    base = np.where(v < dado_h, materials.room_colour(room, RoomColour.DADO),
                    materials.room_colour(room, RoomColour.PAINT))
    # one mid-scale noise serves as plaster mottling and, thresholded, as scuff marks
    mid = value_noise(u, v, seed, cell=SCUFF_CELL, aspect=0.5)
    tone = 1.0 + 0.05 * footprint_fade(w, SCUFF_CELL) * signed(mid) + fractal(u, v, seed, w, ((0.01, 0.06),))
    tone *= _scuffs(mid, v)
    rail = line_coverage(np.abs(v - dado_h), 0.012, w) * (dado_h > 0)
    skirting = line_coverage(v, SKIRTING_HEIGHT, w)
    frame = _frame_cover(building, s, u, v, w)
    over = np.where(frame > 0, materials.shared(SharedColour.FRAME),
                    np.where(skirting > 0, materials.shared(SharedColour.SKIRTING),
                             materials.room_colour(room, RoomColour.RAIL)))
    alpha = np.maximum(np.maximum(rail, skirting), frame)
    return Paint(base, over.astype(np.int32), alpha, tone * _wall_light(building, s, u, v), u)


def _scuffs(mid: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Darkening factor of dark marks from mid-scale noise, denser near the floor (shoes, trolleys)."""
    low = np.clip(1.3 - v * np.float32(1 / 1.1), 0.35, 1.0)
    return 1.0 - 0.3 * np.clip((mid * low - 0.7) * 9.0, 0.0, 1.0)


def _frame_cover(building: Building, s: np.ndarray, u: np.ndarray, v: np.ndarray,
                 w: np.ndarray) -> np.ndarray:
    """Coverage of the door frame: strips beside openings and along the bottom of lintels."""
    below = v < building.config.door_height + FRAME_WIDTH
    cover = np.maximum(line_coverage(u - building.u_lo[s], FRAME_WIDTH, w) * (building.door_lo[s] & below),
                       line_coverage(building.u_hi[s] - u, FRAME_WIDTH, w) * (building.door_hi[s] & below))
    lintel = building.z_lo[s] > 0
    return np.maximum(cover, line_coverage(v - building.z_lo[s], FRAME_WIDTH, w) * lintel)


def _wall_light(building: Building, s: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Orientation-dependent brightness with darkening into floor, ceiling and corners."""
    n = building.normal[s]
    facing = 0.86 + 0.14 * (0.6 * n[:, 0] + 0.8 * n[:, 1])
    height = building.config.wall_height
    corner = np.minimum(np.where(building.door_lo[s], 9.0, u - building.u_lo[s]),
                        np.where(building.door_hi[s], 9.0, building.u_hi[s] - u)).astype(np.float32)
    occlusion = (1.0 - 0.16 * np.exp(v * np.float32(-1 / 0.12)) - 0.12 * np.exp((v - height) * np.float32(1 / 0.15))
                 - 0.12 * np.exp(np.maximum(corner, 0.0) * np.float32(-1 / 0.18)))
    return facing * occlusion * (0.93 + 0.07 * v / height)


def _floor(building: Building, materials: Materials, hits: Hits) -> Paint:
    """Tiles with per-tile tone, grout lines, terrazzo flecks and wear; paving outside."""
    p, w = hits.point, hits.footprint
    x, y = p[:, 0], p[:, 1]
    room = building.room_at(p[:, :2]) + 1
    seed = building.seed[hits.surface]
    size = materials.tile[room]
    gx, gy = x / size, y / size
    ix, iy = np.floor(gx), np.floor(gy)
    edge = np.minimum(np.minimum(gx - ix, 1 - gx + ix), np.minimum(gy - iy, 1 - gy + iy)) * size
    tile_tone = 1.0 + 0.16 * signed(hash_unit(ix, iy, seed + room.astype(np.uint32)))
    flecks = fractal(x, y, seed, w, ((0.03, 0.07), (0.008, 0.12)))
    base = materials.room_colour(room, RoomColour.FLOOR)
    over = materials.room_colour(room, RoomColour.GROUT)
    alpha = line_coverage(edge, 0.003, w)
    outside = (room == 0) & ~building.plan.is_free(p[:, :2])
    base[outside] = materials.shared(SharedColour.PAVING)
    alpha[outside] = 0.0
    tile_tone[outside] = 1.0
    return Paint(base, over, alpha, tile_tone + flecks)


def _ceiling(building: Building, materials: Materials, hits: Hits) -> Paint:
    """Suspended ceiling: fissured mineral tiles on a T-bar grid, some tiles light panels."""
    p, w = hits.point, hits.footprint
    x, y = p[:, 0], p[:, 1]
    seed = building.seed[hits.surface]
    room = building.room_at(p[:, :2]) + 1
    gx, gy = x * np.float32(1 / CEILING_TILE), y * np.float32(1 / CEILING_TILE)
    ix, iy = np.floor(gx).astype(np.int32), np.floor(gy).astype(np.int32)
    fx, fy = gx - ix, gy - iy
    edge = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)) * CEILING_TILE
    tone = 1.0 + 0.05 * signed(hash_unit(ix, iy, seed)) + fractal(x, y, seed, w, ((0.04, 0.04), (0.01, 0.09)))
    offset = materials.light_offset[room]
    light = ((ix + offset[:, 0]) % 3 == 0) & ((iy + offset[:, 1]) % 4 == 0) & (room > 0)
    louvre = line_coverage(np.abs(((fx * 4) % 1) - 0.5) * (CEILING_TILE / 4), 0.004, w)
    base = np.where(light, materials.shared(SharedColour.LIGHT), materials.shared(SharedColour.CEILING))
    tone = np.where(light, 1.0 - 0.25 * louvre, tone)
    alpha = line_coverage(edge, 0.012, w)
    n = len(p)
    return Paint(base.astype(np.int32), np.full(n, materials.shared(SharedColour.T_BAR), np.int32), alpha, tone)
