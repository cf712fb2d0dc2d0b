"""Per-room material choices (paint, dado, floor covering, ceiling lights), drawn from a seeded hash."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from evac.synth.noise import hash_unit

PAINTS = np.array([
    [0.92, 0.91, 0.87], [0.93, 0.88, 0.76], [0.82, 0.83, 0.83], [0.78, 0.86, 0.76],
    [0.76, 0.83, 0.90], [0.87, 0.80, 0.68], [0.95, 0.91, 0.70], [0.93, 0.80, 0.74],
    [0.86, 0.89, 0.93], [0.88, 0.86, 0.80],
], dtype=np.float32)
"""Wall paints (linear-ish RGB in [0, 1]): off-white, cream, grey, pale green, pale blue, sand, ..."""

FLOORS = np.array([
    [0.55, 0.55, 0.53], [0.66, 0.60, 0.50], [0.45, 0.50, 0.55], [0.48, 0.55, 0.47],
    [0.60, 0.42, 0.33], [0.72, 0.70, 0.66], [0.50, 0.45, 0.42],
], dtype=np.float32)
"""Floor coverings: grey linoleum, beige terrazzo, blue-grey, green, red-brown vinyl, light stone, taupe."""

TILE_SIZES = np.array([0.3, 0.4, 0.5, 0.6], dtype=np.float32)
"""Floor tile edge lengths (m)."""

FRAME_COLOURS = np.array([[0.93, 0.93, 0.90], [0.45, 0.32, 0.22], [0.55, 0.57, 0.60]], dtype=np.float32)
"""Door frames: white gloss, stained wood, grey steel (one choice per building)."""


class RoomColour(IntEnum):
    """Palette entries every room has (palette index = ROOM_STRIDE * (room + 1) + entry)."""

    PAINT = 0
    DADO = 1
    RAIL = 2
    FLOOR = 3
    GROUT = 4


ROOM_STRIDE = len(RoomColour)


class SharedColour(IntEnum):
    """Palette entries shared by the building (palette index = shared_base + entry)."""

    SKIRTING = 0
    FRAME = 1
    LIGHT = 2
    CEILING = 3
    T_BAR = 4
    PAVING = 5


SHARED_COLOURS = {
    SharedColour.SKIRTING: [0.28, 0.27, 0.26], SharedColour.LIGHT: [1.0, 0.99, 0.95],
    SharedColour.CEILING: [0.86, 0.85, 0.83], SharedColour.T_BAR: [0.78, 0.78, 0.77],
    SharedColour.PAVING: [0.50, 0.49, 0.46],
}


@dataclass(frozen=True)
class Materials:
    """Material parameters per room label (index = room label + 1; index 0 = openings/outside).

    Attributes:
        paint: (R, 3) upper wall colour.
        dado: (R, 3) lower wall colour (equal to paint where the room has no dado).
        dado_height: (R,) height of the dado rail (m), 0 for none.
        floor: (R, 3) floor base colour.
        tile: (R,) floor tile size (m).
        light_offset: (R, 2) int lattice offset of the ceiling light pattern.
        palette: (P, 3) every colour a surface can take (see RoomColour, SharedColour).
    """

    paint: np.ndarray
    dado: np.ndarray
    dado_height: np.ndarray
    floor: np.ndarray
    tile: np.ndarray
    light_offset: np.ndarray
    palette: np.ndarray

    @property
    def shared_base(self) -> int:
        """Palette index of the first shared colour."""
        return ROOM_STRIDE * len(self.tile)

    def room_colour(self, room_index: np.ndarray, entry: RoomColour) -> np.ndarray:
        """Palette indices of a room colour for room indices (room label + 1)."""
        return (ROOM_STRIDE * np.asarray(room_index) + int(entry)).astype(np.int32)

    def shared(self, entry: SharedColour) -> int:
        """Palette index of a shared colour."""
        return self.shared_base + int(entry)


def room_materials(room_count: int, *, seed: int) -> Materials:
    """Draw materials for rooms ``-1 .. room_count - 1`` from the seed."""
    ids = np.arange(room_count + 1)
    pick = lambda salt, n: (hash_unit(ids, salt, seed) * n).astype(int)
    jitter = lambda salt: 1.0 + 0.06 * (hash_unit(ids, salt, seed)[:, None] - 0.5)
    paint = PAINTS[pick(1, len(PAINTS))] * jitter(2)
    has_dado = hash_unit(ids, 3, seed) < 0.4
    dado = np.where(has_dado[:, None], PAINTS[pick(4, len(PAINTS))] * 0.78, paint)
    dado_height = np.where(has_dado, 0.9 + 0.3 * hash_unit(ids, 5, seed), 0.0)
    floor = FLOORS[pick(6, len(FLOORS))] * jitter(7)
    floor[0] = [0.42, 0.42, 0.42]  # door thresholds and outside: grey metal / paving
    tile = TILE_SIZES[pick(8, len(TILE_SIZES))]
    light_offset = np.stack([pick(9, 3), pick(10, 4)], axis=1)
    per_room = np.stack([paint, dado, dado * 0.6, floor, floor * 0.45], axis=1).reshape(-1, 3)
    shared = np.array([SHARED_COLOURS.get(entry, [0.0, 0.0, 0.0]) for entry in SharedColour])
    shared[SharedColour.FRAME] = FRAME_COLOURS[int(hash_unit(0, 11, seed) * len(FRAME_COLOURS))]
    return Materials(paint=paint.astype(np.float32), dado=dado.astype(np.float32),
                     dado_height=dado_height.astype(np.float32), floor=floor.astype(np.float32),
                     tile=tile, light_offset=light_offset,
                     palette=np.concatenate([per_room, shared]).astype(np.float32))
