"""Things on the walls: posters, notices, notice boards, whiteboards, room-number plates, EXIT signs.

Placement is drawn once per building from the seed: every wall run gets its own
sequence of items along it, so no two walls look alike. Each item's picture is
generated on first sight from its own seed (photographs from ``skimage.data``
cropped, flipped and re-toned; text set with OpenCV's Hershey fonts from random
words) and kept in a small LRU cache with a mip pyramid; nothing is stored on disk.
Lookups go through a slot grid along each run, so finding the item under a pixel
costs a few gathers.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import cv2
import numba
import numpy as np
from scipy import ndimage

from evac.synth.building import Building, SurfaceKind, corridor_rooms

SLOT = 0.25
"""Slot length (m) of the lookup grid along each wall run; items keep at least this far apart."""
TEXELS_PER_METRE = 420
"""Picture resolution of wall items."""
CACHE_SIZE = 256
"""Item pictures kept in memory."""
PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry",
          "camera", "moon", "coins", "clock", "horse", "text", "page", "retina", "colorwheel", "cell")
"""``skimage.data`` photographs used as poster content."""
WORDS = ("school", "science", "fair", "library", "hours", "sports", "day", "club", "music", "art", "room",
         "meeting", "exam", "timetable", "lunch", "menu", "safety", "first", "aid", "fire", "drill",
         "please", "keep", "clear", "notice", "welcome", "week", "term", "parents", "evening", "chess",
         "robotics", "choir", "trip", "museum", "maths", "history", "lab", "quiet", "zone", "recycle")


class DecalKind(IntEnum):
    """What hangs on the wall."""

    POSTER = 0
    NOTICE = 1
    BOARD = 2
    WHITEBOARD = 3
    PLATE = 4
    EXIT_SIGN = 5


SIZES = {  # width range, height range (m), bottom edge range (m)
    DecalKind.POSTER: ((0.45, 0.85), (0.6, 1.0), (1.0, 1.3)),
    DecalKind.NOTICE: ((0.21, 0.42), (0.3, 0.42), (1.2, 1.5)),
    DecalKind.BOARD: ((0.9, 1.5), (0.6, 0.9), (1.0, 1.2)),
}


@dataclass(frozen=True)
class DecalTable:
    """Every item: its surface, extent in surface coordinates, kind, seed and label text."""

    surface: np.ndarray
    u0: np.ndarray
    u1: np.ndarray
    v0: np.ndarray
    v1: np.ndarray
    kind: np.ndarray
    seed: np.ndarray
    text: list[str]


class Decals:
    """Wall items of one building and their lookup grid.

    Arguments:
        building: the extruded floorplan.
        seed: placement and picture seed.
    """

    def __init__(self, building: Building, *, seed: int):
        self.building = building
        self.table = place_decals(building, seed=seed)
        length = np.where(building.kind == SurfaceKind.WALL, building.u_hi - building.u_lo, 0.0)
        self.slots = np.ceil(length / SLOT).astype(np.int64) + 1
        self.offset = np.concatenate([[0], np.cumsum(self.slots)[:-1]])
        self.slot_item = np.full(int(self.slots.sum()), -1, dtype=np.int32)
        t = self.table
        for item in range(len(t.surface)):
            s = t.surface[item]
            first = int((t.u0[item] - building.u_lo[s]) // SLOT)
            last = int((t.u1[item] - building.u_lo[s]) // SLOT)
            self.slot_item[self.offset[s] + first : self.offset[s] + last + 1] = item
        self._pictures: OrderedDict[int, list[np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.table.surface)

    def paint(self, colour: np.ndarray, index: np.ndarray, surface: np.ndarray, u: np.ndarray, v: np.ndarray,
              footprint: np.ndarray, light: np.ndarray) -> None:
        """Overwrite ``colour[index]`` where wall points (surface, u, v, ... per index) lie on an item."""
        b, t = self.building, self.table
        item = np.empty(len(u), dtype=np.int32)
        _locate(surface, u, v, b.u_lo, self.slots, self.offset, self.slot_item, t.u0, t.u1, t.v0, t.v1, item)
        on = np.flatnonzero(item >= 0)
        if not len(on):
            return
        k = item[on]
        order = np.argsort(k, kind="stable")
        on, k = on[order], k[order]
        starts = np.flatnonzero(np.diff(k, prepend=-1))
        for start, stop in zip(starts, [*starts[1:], len(k)]):
            which, pixels = int(k[start]), on[start:stop]
            colour[index[pixels]] = self._sample(which, u[pixels], v[pixels], footprint[pixels]) * light[pixels, None]

    def picture(self, item: int) -> list[np.ndarray]:
        """The mip pyramid (float32 RGB in [0, 1], finest first) of an item, generated on first use."""
        if item in self._pictures:
            self._pictures.move_to_end(item)
            return self._pictures[item]
        t = self.table
        width = max(int((t.u1[item] - t.u0[item]) * TEXELS_PER_METRE), 8)
        height = max(int((t.v1[item] - t.v0[item]) * TEXELS_PER_METRE), 8)
        image = draw(DecalKind(int(t.kind[item])), width, height, seed=int(t.seed[item]), text=t.text[item])
        pyramid = [image.astype(np.float32) / 255.0]
        while min(pyramid[-1].shape[:2]) > 8:
            pyramid.append(cv2.pyrDown(pyramid[-1]))
        self._pictures[item] = pyramid
        if len(self._pictures) > CACHE_SIZE:
            self._pictures.popitem(last=False)
        return pyramid

    def _sample(self, item: int, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Bilinear look-up at the mip level matching the median pixel footprint."""
        t = self.table
        pyramid = self.picture(item)
        texel = 1.0 / TEXELS_PER_METRE
        level = int(np.clip(np.round(np.log2(max(float(np.median(footprint)) / texel, 1.0))), 0, len(pyramid) - 1))
        image = pyramid[level]
        h, w = image.shape[:2]
        x = (u - t.u0[item]) / (t.u1[item] - t.u0[item]) * w - 0.5
        y = (t.v1[item] - v) / (t.v1[item] - t.v0[item]) * h - 0.5
        x = np.clip(x, 0, w - 1.001)
        y = np.clip(y, 0, h - 1.001)
        out = np.empty((len(x), 3), dtype=np.float32)
        _bilinear(image, x.astype(np.float32), y.astype(np.float32), out)
        return out


@numba.njit(cache=True)
def _locate(surface, u, v, u_lo, slots, offset, slot_item, u0, u1, v0, v1, item):  # pragma: no cover
    """Item under each wall point (-1: bare wall), through the slot grid along its run."""
    for i in range(u.shape[0]):
        s = surface[i]
        slot = min(max(int((u[i] - u_lo[s]) * (1.0 / SLOT)), 0), slots[s] - 1)
        k = slot_item[offset[s] + slot]
        item[i] = k if k >= 0 and u0[k] <= u[i] <= u1[k] and v0[k] <= v[i] <= v1[k] else -1


@numba.njit(cache=True)
def _bilinear(image, x, y, out):  # pragma: no cover - compiled
    """Bilinear samples of an (h, w, 3) image at pixel coordinates already clamped inside it."""
    for i in range(x.shape[0]):
        x0, y0 = int(x[i]), int(y[i])
        fx, fy = x[i] - x0, y[i] - y0
        for c in range(3):
            top = image[y0, x0, c] * (1 - fx) + image[y0, x0 + 1, c] * fx
            bottom = image[y0 + 1, x0, c] * (1 - fx) + image[y0 + 1, x0 + 1, c] * fx
            out[i, c] = top * (1 - fy) + bottom * fy


def place_decals(building: Building, *, seed: int) -> DecalTable:
    """Draw the items of every wall run: plates beside corridor doors, EXIT signs over exits,
    a whiteboard per room, then posters, notices and boards along the rest."""
    rng = np.random.default_rng([seed, 0xDECA1])
    rows: list[tuple] = []
    corridors = corridor_rooms(building)
    exits = building.plan.exit_mask() >= 0
    whiteboard_of_room = _longest_walls(building, corridors)
    for s in np.flatnonzero(building.kind == SurfaceKind.WALL):
        lo, hi = float(building.u_lo[s]), float(building.u_hi[s])
        in_corridor = int(building.room[s]) in corridors
        if building.z_lo[s] > 0:  # a lintel: EXIT sign over exits
            if _over_exit(building, s, exits) and hi - lo > 0.5:
                mid = (lo + hi) / 2
                rows.append((s, mid - 0.2, mid + 0.2, 2.3, 2.48, DecalKind.EXIT_SIGN, rng.integers(2**31), "EXIT"))
            continue
        taken: list[tuple[float, float]] = []
        if in_corridor:
            for end, sign in ((lo, 1.0), (hi, -1.0)):
                if (building.door_lo[s] if sign > 0 else building.door_hi[s]) and hi - lo > 0.8:
                    a, c = sorted((end + sign * 0.16, end + sign * 0.36))
                    rows.append((s, a, c, 1.42, 1.56, DecalKind.PLATE, rng.integers(2**31),
                                 _door_name(building, s, end)))
                    taken.append((a, c))
        if whiteboard_of_room.get(int(building.room[s])) == s and hi - lo > 3.2:
            mid = (lo + hi) / 2 + rng.uniform(-0.3, 0.3) * (hi - lo - 3.0) / 2
            rows.append((s, mid - 1.2, mid + 1.2, 0.9, 2.05, DecalKind.WHITEBOARD, rng.integers(2**31), ""))
            taken.append((mid - 1.2, mid + 1.2))
        rows += _fill_run(s, lo, hi, taken, rng, corridor=in_corridor)
    columns = list(zip(*rows)) if rows else [[]] * 8
    return DecalTable(surface=np.array(columns[0], dtype=np.int32), u0=np.array(columns[1], np.float32),
                      u1=np.array(columns[2], np.float32), v0=np.array(columns[3], np.float32),
                      v1=np.array(columns[4], np.float32), kind=np.array(columns[5], np.int8),
                      seed=np.array(columns[6], np.int64), text=list(columns[7]))


def _fill_run(s: int, lo: float, hi: float, taken: list[tuple[float, float]], rng: np.random.Generator, *,
              corridor: bool) -> list[tuple]:
    """Posters, notices and boards along a run, with random gaps, clear of door frames and taken spans."""
    rows = []
    u = lo + 0.3 + rng.uniform(0.0, 0.8)
    kinds = [DecalKind.POSTER, DecalKind.NOTICE, DecalKind.BOARD]
    weights = np.array([0.45, 0.4, 0.15])
    while True:
        kind = kinds[int(rng.choice(3, p=weights))]
        (w0, w1), (h0, h1), (b0, b1) = SIZES[kind]
        width, height, bottom = rng.uniform(w0, w1), rng.uniform(h0, h1), rng.uniform(b0, b1)
        if u + width > hi - 0.3:
            break
        if all(u + width + SLOT <= a or u >= c + SLOT for a, c in taken):
            rows.append((s, u, u + width, bottom, min(bottom + height, 2.05), kind, rng.integers(2**31), ""))
        u += width + SLOT + rng.exponential(0.8 if corridor else 1.4)
    return rows


def _surface_centre(building: Building, s: int) -> np.ndarray:
    return building.vertices[4 * s : 4 * s + 4].mean(axis=0)


def _over_exit(building: Building, s: int, exits: np.ndarray) -> bool:
    """Whether a lintel surface belongs to an exit opening (the cell just behind it is an exit)."""
    behind = _surface_centre(building, s)[:2] - building.normal[s, :2] * building.plan.resolution / 2
    row, col = building.plan.world_to_cell(behind)
    return bool(building.plan.in_bounds(row, col) and exits[row, col])


def _door_name(building: Building, s: int, end_u: float) -> str:
    """Name of the door nearest to one end of a wall run."""
    centre = _surface_centre(building, s)
    axis = building.u_axis[s, :2]
    along = float(centre[:2] @ axis)
    point = centre[:2] + axis * (end_u - along)
    doors = building.plan.doors
    if not doors:
        return ""
    distance = [np.linalg.norm(np.mean(d.polygon, axis=0) - point) for d in doors]
    return doors[int(np.argmin(distance))].name


def _longest_walls(building: Building, corridors: set[int]) -> dict[int, int]:
    """For every room that is not a corridor: its longest full-height wall surface."""
    best: dict[int, int] = {}
    length = building.u_hi - building.u_lo
    for s in np.flatnonzero((building.kind == SurfaceKind.WALL) & (building.z_lo == 0)):
        room = int(building.room[s])
        if room in corridors or room < 0:
            continue
        if room not in best or length[s] > length[best[room]]:
            best[room] = int(s)
    return best


# ---- pictures ---------------------------------------------------------------------------------


def draw(kind: DecalKind, width: int, height: int, *, seed: int, text: str = "") -> np.ndarray:
    """The picture (height, width, 3) uint8 RGB of an item."""
    rng = np.random.default_rng(seed)
    painter = {DecalKind.POSTER: _poster, DecalKind.NOTICE: _notice, DecalKind.BOARD: _board,
               DecalKind.WHITEBOARD: _whiteboard, DecalKind.PLATE: _plate, DecalKind.EXIT_SIGN: _exit_sign}[kind]
    return painter(width, height, rng, text)


@lru_cache(maxsize=len(PHOTOS))
def _photo(name: str) -> np.ndarray:
    import skimage.data

    image = getattr(skimage.data, name)()
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3]).astype(np.uint8)


def _words(rng: np.random.Generator, count: int) -> str:
    return " ".join(WORDS[int(i)] for i in rng.integers(len(WORDS), size=count))


def _poster(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A photograph crop with a coloured frame and a title."""
    photo = _photo(PHOTOS[int(rng.integers(len(PHOTOS)))])
    ph, pw = photo.shape[:2]
    scale = rng.uniform(0.35, 0.8)
    aspect = width / height
    ch = int(min(ph, pw / aspect) * scale)
    cw = int(ch * aspect)
    y, x = int(rng.integers(0, ph - ch + 1)), int(rng.integers(0, pw - cw + 1))
    crop = photo[y : y + ch, x : x + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    gain = rng.uniform(0.75, 1.2, size=3)
    crop = np.clip(crop.astype(np.float32) * gain + rng.uniform(-20, 20), 0, 255).astype(np.uint8)
    canvas = np.empty((height, width, 3), np.uint8)
    canvas[:] = rng.integers(30, 250, size=3)
    border = max(width // 18, 2)
    title = int(height * rng.uniform(0.12, 0.2))
    canvas[border : height - title, border : width - border] = cv2.resize(
        np.ascontiguousarray(crop), (width - 2 * border, height - title - border), interpolation=cv2.INTER_AREA)
    ink = (255, 255, 255) if canvas[0, 0].mean() < 128 else (20, 20, 20)
    _text_line(canvas, _words(rng, 2).upper(), (border, height - title // 3), width - 2 * border, title * 0.5, ink)
    return canvas


def _notice(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A printed page: coloured heading, lines of text, sometimes a table."""
    paper = np.array([[250, 250, 245], [252, 246, 200], [250, 225, 230], [225, 240, 252]])[int(rng.integers(4))]
    canvas = np.empty((height, width, 3), np.uint8)
    canvas[:] = paper
    margin = max(width // 12, 2)
    line = max(height // 22, 4)
    heading = tuple(int(c) for c in rng.integers(0, 180, size=3))
    _text_line(canvas, _words(rng, 2).upper(), (margin, margin + 2 * line), width - 2 * margin, 1.6 * line, heading)
    y = margin + 4 * line
    table = rng.random() < 0.3
    while y < height - margin:
        if table:
            cv2.line(canvas, (margin, y), (width - margin, y), (60, 60, 60), 1)
            for x in np.linspace(margin, width - margin, 4).astype(int):
                cv2.line(canvas, (int(x), y - line), (int(x), y), (60, 60, 60), 1)
        _text_line(canvas, _words(rng, int(rng.integers(3, 7))), (margin, y), width - 2 * margin, 0.8 * line,
                   (30, 30, 30))
        y += int(line * rng.uniform(1.2, 1.8))
    return canvas


def _board(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A cork notice board with a wooden frame and several pinned pages and photos."""
    cork = rng.normal(0, 1, size=(height // 4 + 1, width // 4 + 1))
    cork = cv2.resize(ndimage.gaussian_filter(cork, 0.8), (width, height))
    canvas = np.clip(np.stack([150 + 25 * cork, 105 + 20 * cork, 60 + 15 * cork], axis=2), 0, 255).astype(np.uint8)
    frame = max(width // 40, 3)
    canvas[:frame], canvas[-frame:], canvas[:, :frame], canvas[:, -frame:] = 90, 90, 90, 90
    for _ in range(int(rng.integers(3, 7))):
        w = int(width * rng.uniform(0.15, 0.3))
        h = int(w * rng.uniform(0.9, 1.5))
        if w >= width - 2 * frame or h >= height - 2 * frame:
            continue
        x = int(rng.integers(frame, width - frame - w))
        y = int(rng.integers(frame, height - frame - h))
        page = (_poster if rng.random() < 0.3 else _notice)(w, h, rng, "")
        canvas[y : y + h, x : x + w] = page
        cv2.circle(canvas, (x + w // 2, y + 4), 3, tuple(int(c) for c in rng.integers(0, 255, 3)), -1)
    return canvas


def _whiteboard(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A whiteboard in an aluminium frame with marker writing and sketches."""
    canvas = np.full((height, width, 3), 242, np.uint8)
    frame = max(width // 120, 3)
    canvas[:frame], canvas[-frame:], canvas[:, :frame], canvas[:, -frame:] = 170, 170, 170, 170
    markers = [(20, 40, 160), (170, 30, 30), (25, 25, 25), (20, 120, 40)]
    y = int(height * rng.uniform(0.1, 0.2))
    while y < height * 0.85:
        x = int(width * rng.uniform(0.04, 0.3))
        colour = markers[int(rng.integers(len(markers)))]
        _text_line(canvas, _words(rng, int(rng.integers(1, 5))), (x, y), width - x - 2 * frame,
                   height * rng.uniform(0.05, 0.08), colour, font=cv2.FONT_HERSHEY_SCRIPT_SIMPLEX)
        y += int(height * rng.uniform(0.1, 0.2))
    for _ in range(int(rng.integers(1, 4))):  # sketches
        pts = rng.uniform([0.5 * width, 0.1 * height], [0.95 * width, 0.9 * height], size=(5, 2)).astype(np.int32)
        cv2.polylines(canvas, [pts], bool(rng.random() < 0.5), markers[int(rng.integers(len(markers)))], 2,
                      cv2.LINE_AA)
    return canvas


def _plate(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A room-number plate."""
    background = [(30, 50, 110), (40, 40, 40), (200, 200, 195)][int(rng.integers(3))]
    canvas = np.empty((height, width, 3), np.uint8)
    canvas[:] = background
    ink = (250, 250, 250) if np.mean(background) < 128 else (20, 20, 20)
    _text_line(canvas, text or "?", (width // 10, int(height * 0.7)), int(width * 0.8), height * 0.55, ink)
    return canvas


def _exit_sign(width: int, height: int, rng: np.random.Generator, text: str) -> np.ndarray:
    """A green EXIT sign with an arrow."""
    canvas = np.empty((height, width, 3), np.uint8)
    canvas[:] = (20, 150, 70)
    _text_line(canvas, text or "EXIT", (width // 12, int(height * 0.72)), int(width * 0.55), height * 0.55,
               (250, 250, 250))
    tip, tail = (int(width * 0.93), height // 2), (int(width * 0.68), height // 2)
    if rng.random() < 0.5:
        tip, tail = (int(width * 0.68), height // 2), (int(width * 0.93), height // 2)
    cv2.arrowedLine(canvas, tail, tip, (250, 250, 250), max(height // 10, 2), cv2.LINE_AA, tipLength=0.5)
    return canvas


def _text_line(canvas: np.ndarray, text: str, origin: tuple[int, int], max_width: int, height: float,
               colour, *, font: int = cv2.FONT_HERSHEY_SIMPLEX) -> None:
    """Write one line of text whose cap height is about ``height`` px, shrunk to fit ``max_width``."""
    scale = max(height / 22.0, 0.2)
    thickness = max(int(scale * 2), 1)
    (w, _), _ = cv2.getTextSize(text, font, scale, thickness)
    if w > max_width > 0:
        scale *= max_width / w
        thickness = max(int(scale * 2), 1)
    cv2.putText(canvas, text, (int(origin[0]), int(origin[1])), font, scale, tuple(int(c) for c in colour),
                thickness, cv2.LINE_AA)
