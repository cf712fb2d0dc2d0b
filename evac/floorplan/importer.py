"""Import a building map made elsewhere (a ROS map_server SLAM map, an image of a plan, a DXF drawing, a 3D
model sliced at a height) into the project's floorplan.

SLAM maps leak: unknown space painted in a grey the thresholds call free, walls with gaps, specks of
free space outside. The import

1. classifies cells as wall (above ``occupied_thresh``), free (below ``free_thresh`` and not part of a
   large uniform mid-grey area, :func:`evac.floorplan.check.grey_areas`) and unknown (the rest);
2. finds the building's outline: the area its walls (and the exits) enclose once gaps narrower than a
   door are bridged (the walls grown by half a door width enclose it; the outside grows back to the walls);
3. makes everything outside the outline wall (``--outside auto``), and the outline's own cells too, except
   at exits (so a wall gap ends in a wall cell); unknown cells inside become wall or free (``--unknown-as``);
   drops free specks;
4. takes the exits given, or else proposes the openings of the outline wider than a door (the user
   confirms them);

so no walkable cell touches the outside: gaps in the wall end at the outline, except where an exit is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from evac.floorplan.check import EIGHT, FOUR, CheckConfig, grey_areas
from evac.floorplan.io import Occupancy, read, read_image
from evac.floorplan.model import Floorplan, FloorplanError, Region


class UnknownAs(str, Enum):
    """What unknown cells inside the building become."""

    WALL = "wall"
    FREE = "free"


class Outside(str, Enum):
    """How the outside of the building is found."""

    AUTO = "auto"  # everything outside the walls' outline (gaps narrower than a door bridged) is outside
    NONE = "none"  # keep the map as it is


@dataclass(frozen=True, kw_only=True)
class ImportConfig:
    """Settings of :func:`import_slam_map`.

    Attributes:
        unknown_as: unknown cells inside the outline become wall (default: nobody has seen that floor) or free.
        outside: ``auto`` makes everything outside the building's outline wall; ``none`` keeps the map.
        door_width_m: wall gaps narrower than this (m) are bridged when the outline is found; openings this
            wide or wider are doors (0.9 m: a standard single door leaf is 0.8-0.9 m clear).
        exit_min_m: openings of the outline at least this wide (m) are proposed as exits when none are given
            (the doors of the authors' real SLAM map are 0.7 m gaps in its walls).
        max_opening_m: the widest opening of the outline that is bridged when the walls with the exits do
            not enclose the building (m); those openings are proposed as exits.
        min_room_m2: free areas smaller than this (m2) are dropped (SLAM specks, e.g. between furniture).
        check: thresholds of the mid-grey "looks unknown" test.
    """

    unknown_as: UnknownAs = UnknownAs.WALL
    outside: Outside = Outside.AUTO
    door_width_m: float = 0.9
    exit_min_m: float = 0.6
    max_opening_m: float = 6.0
    min_room_m2: float = 0.5
    check: CheckConfig = field(default_factory=CheckConfig)


ENCLOSED_SHARE = 0.5
"""The outline encloses the building when it holds at least this share of the map's free cells."""


@dataclass(frozen=True)
class Imported:
    """The result of an import.

    Attributes:
        plan: the floorplan (exits given or proposed).
        proposed: True when the exits were found as openings of the outline (to be confirmed by the user).
        bridged_m: the widest gap (m) the outline had to bridge.
        outside_m2: free area (m2) of the source made wall because it lies outside the outline.
        dropped_m2: free area (m2) dropped as specks.
    """

    plan: Floorplan
    proposed: bool
    bridged_m: float
    outside_m2: float
    dropped_m2: float


def import_slam_map(yaml_path: str | Path, *, exits: tuple[Region, ...] = (),
                    config: ImportConfig = ImportConfig()) -> Imported:
    """Import a ROS map_server map (YAML + PGM/PNG, grey or colour) as a floorplan.

    Arguments:
        yaml_path: the map_server YAML; its ``exits:`` are used when ``exits`` is empty.
        exits: exit regions in world metres (``--exit``); gaps are not bridged there.

    Raises:
        FloorplanError: unreadable map, or no outline / no exits found.
    """
    source, occupancy = read(yaml_path)
    wall, free, unknown = _classify(source, occupancy, config)
    return _imported(source, wall, free, unknown, exits=tuple(exits) or tuple(source.exits), config=config)


def import_plan_image(image_path: str | Path, *, scale_m: float, exits: tuple[Region, ...] = (),
                      config: ImportConfig = ImportConfig()) -> Imported:
    """Import an image of a plan (a fire-escape plan: dark lines on a light ground) as a floorplan.

    Walls are the pixels darker than Otsu's threshold; everything else is floor (room colours and
    labels included); the lower-left corner is the origin.

    Arguments:
        image_path: PNG/JPEG/... of the plan.
        scale_m: metres per pixel.
        exits: exit regions in world metres, else the openings of the outline are proposed.
    """
    grey = read_image(Path(image_path))
    threshold, _ = cv2.threshold(np.clip(grey, 0, 255).astype(np.uint8), 0, 255,
                                 cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    wall = grey <= threshold
    if not wall.any() or wall.all():
        raise FloorplanError(f"{image_path}: no dark lines on a light ground (walls) found")
    source = Floorplan(free=~wall, resolution=scale_m, origin=(0.0, 0.0), name=Path(image_path).stem)
    return _imported(source, wall, ~wall, np.zeros_like(wall), exits=tuple(exits), config=config)


MAX_CELLS = 25_000_000
"""Largest floorplan grid a drawing or model is rasterized to (a 500 m x 500 m site at 0.1 m per cell)."""
MODEL_MARGIN_M = 1.0
"""Free margin (m) around a sliced model's or drawing's walls, so the outside surrounds the building."""


def import_model(model_path: str | Path, *, slice_height_m: float, scale_m: float, up: str = "z",
                 exits: tuple[Region, ...] = (), config: ImportConfig = ImportConfig()) -> Imported:
    """Import a 3D model of the building (glTF/OBJ/PLY/STL, e.g. exported from BIM) sliced at a height.

    The mesh is cut by the horizontal plane ``slice_height_m`` above its lowest point (trimesh); the cut's
    segments drawn at ``scale_m`` metres per cell, and the space between a wall's faces (free areas too
    narrow for a person), are the walls; the model's own x, y (for
    ``up`` z; x, -z for ``up`` y, glTF's convention) are the floorplan's.

    Raises:
        FloorplanError: unreadable model, or a slice that cuts nothing.
    """
    import trimesh

    try:
        mesh = trimesh.load(str(model_path), force="mesh")
    except (ValueError, OSError) as err:  # trimesh's errors for unknown or broken files
        raise FloorplanError(f"{model_path}: cannot read the 3D model ({err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or mesh.is_empty:
        raise FloorplanError(f"{model_path}: no mesh in the file")
    to_z_up = np.eye(4) if up == "z" else np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])
    mesh = mesh.copy().apply_transform(to_z_up)
    lowest = float(mesh.bounds[0, 2])
    section = mesh.section(plane_origin=[0.0, 0.0, lowest + slice_height_m], plane_normal=[0.0, 0.0, 1.0])
    if section is None:
        raise FloorplanError(f"{model_path}: the plane {slice_height_m:g} m above the model's lowest point cuts "
                             f"nothing (the model is {float(mesh.extents[2]):.2f} m high)")
    segments = list(section.vertices[section.vertex_nodes][:, :, :2])
    return _imported_lines(segments, scale_m=scale_m, name=Path(model_path).stem, exits=exits, config=config)


DXF_UNITS_M = {1: 0.0254, 2: 0.3048, 4: 0.001, 5: 0.01, 6: 1.0}
"""Metres per drawing unit by the DXF header's ``$INSUNITS`` (inches, feet, mm, cm, m); others: metres."""
DXF_FLATTEN_M = 0.01
"""Arcs and splines are drawn as polylines this close to the curve (m)."""


def import_dxf(dxf_path: str | Path, *, scale_m: float, layers: tuple[str, ...] = (),
               exits: tuple[Region, ...] = (), config: ImportConfig = ImportConfig()) -> Imported:
    """Import a DXF drawing: the lines, polylines, arcs (blocks exploded) of the wall layers are the walls.

    Arguments:
        layers: the wall layers (names, case-insensitive); default: every layer whose name holds "wall",
            else all.
        scale_m: metres per cell of the floorplan.

    Raises:
        FloorplanError: unreadable file, or no wall geometry on the layers.
    """
    import ezdxf
    from ezdxf import disassemble, path

    try:
        document = ezdxf.readfile(str(dxf_path))
    except (OSError, ezdxf.DXFError) as err:
        raise FloorplanError(f"{dxf_path}: cannot read the DXF file ({err})") from None
    unit_m = DXF_UNITS_M.get(int(document.header.get("$INSUNITS", 6)), 1.0)
    entities = [e for e in disassemble.recursive_decompose(document.modelspace())
                if e.dxftype() in ("LINE", "LWPOLYLINE", "POLYLINE", "ARC", "CIRCLE", "ELLIPSE", "SPLINE")]
    names = {e.dxf.layer for e in entities}
    wanted = {n.lower() for n in layers} or {n.lower() for n in names if "wall" in n.lower()} or \
        {n.lower() for n in names}
    polylines = [np.array([(v.x, v.y) for v in path.make_path(e).flattening(DXF_FLATTEN_M / unit_m)]) * unit_m
                 for e in entities if e.dxf.layer.lower() in wanted]
    polylines = [p for p in polylines if len(p) >= 2]
    if not polylines:
        raise FloorplanError(f"{dxf_path}: no lines on the layer(s) {sorted(wanted) or '(none)'}; layers in the "
                             f"file: {sorted(names)}")
    segments = [pair for line in polylines for pair in np.stack([line[:-1], line[1:]], axis=1)]
    return _imported_lines(segments, scale_m=scale_m, name=Path(dxf_path).stem, exits=exits, config=config)


def _imported_lines(segments: list[np.ndarray], *, scale_m: float, name: str, exits: tuple[Region, ...],
                    config: ImportConfig) -> Imported:
    """Import wall segments ((2, 2) world metres each): drawn one cell wide on a grid around them with a
    margin, the space between a wall's faces filled."""
    ends = np.concatenate(segments)
    low = ends.min(axis=0) - MODEL_MARGIN_M
    cols, rows = np.ceil((ends.max(axis=0) + MODEL_MARGIN_M - low) / scale_m).astype(int)
    if rows * cols > MAX_CELLS:
        width, height = (ends.max(axis=0) - ends.min(axis=0)).tolist()
        raise FloorplanError(f"{name}: the walls span {width:.0f} m x {height:.0f} m, {rows * cols:,} cells at "
                             f"{scale_m:g} m per cell (at most {MAX_CELLS:,}): check the drawing's units, or raise "
                             "--scale")
    wall = np.zeros((rows, cols), dtype=np.uint8)
    for segment in segments:
        (c0, r0), (c1, r1) = np.round((segment - low) / scale_m * [1, -1] + [0, rows]).astype(int)
        cv2.line(wall, (int(c0), int(r0)), (int(c1), int(r1)), 1, 1)
    wall = _fill_narrow(wall.astype(bool), scale_m)
    source = Floorplan(free=~wall, resolution=scale_m, origin=(float(low[0]), float(low[1])), name=name)
    return _imported(source, wall, ~wall, np.zeros_like(wall), exits=tuple(exits), config=config)


PERSON_HALF_WIDTH_M = 0.25
"""Free areas nobody fits into (every cell nearer a wall than this, m) are the insides of walls, not floor."""


def _fill_narrow(wall: np.ndarray, resolution: float) -> np.ndarray:
    """The walls with the space between their faces filled: enclosed free areas too narrow for a person."""
    labels, count = ndimage.label(~wall, structure=FOUR)
    clearance = ndimage.distance_transform_edt(~wall) * resolution
    widest = ndimage.maximum(clearance, labels, index=np.arange(1, count + 1))
    narrow = np.flatnonzero(np.asarray(widest) < PERSON_HALF_WIDTH_M) + 1
    return wall | np.isin(labels, narrow)


def _imported(source: Floorplan, wall: np.ndarray, free: np.ndarray, unknown: np.ndarray, *,
              exits: tuple[Region, ...], config: ImportConfig) -> Imported:
    """Outline, outside, unknown and specks, exits given or proposed (the steps of the module docstring)."""
    proposed = not exits
    if proposed:  # a first pass finds the openings, the second takes them as exits
        inside, _ = _outline(source, wall, free, config)
        draft = Floorplan(free=free & inside & ~wall, resolution=source.resolution, origin=source.origin)
        exits = tuple(openings(draft, inside, wall, config))
        if not exits:
            raise FloorplanError(f"{source.name}: no exit given and no opening of the outer wall at least "
                                 f"{config.exit_min_m:g} m wide found: give them with --exit NAME:x0,y0,x1,y1")
    at_exits = _region_mask(source, exits)
    if config.outside is Outside.AUTO:
        inside, bridged_m = _outline(source, wall | at_exits, free, config)
    else:
        inside, bridged_m = np.ones(source.shape, dtype=bool), 0.0
    walkable = (free | (unknown if config.unknown_as is UnknownAs.FREE else False)) & ~wall
    if config.outside is Outside.AUTO:  # a wall cell between the floor and the outside, except at exits
        walkable &= inside & (~ndimage.binary_dilation(~inside, structure=EIGHT) | at_exits)
    kept = _drop_specks(walkable, source.resolution, config.min_room_m2)
    plan = Floorplan(free=kept, resolution=source.resolution, origin=source.origin, exits=list(exits),
                     doors=source.doors, name=source.name)
    cell_m2 = source.resolution**2
    return Imported(plan=plan, proposed=proposed, bridged_m=bridged_m,
                    outside_m2=float((free & ~inside).sum() * cell_m2),
                    dropped_m2=float((walkable & ~kept).sum() * cell_m2))


def openings(plan: Floorplan, inside: np.ndarray, wall: np.ndarray, config: ImportConfig) -> list[Region]:
    """Openings of the outline at least ``config.exit_min_m`` wide: runs of its edge cells that are no wall
    and lie next to the free floor, each as a rect region reaching two cells beyond the run."""
    edge = inside & ndimage.binary_dilation(~inside, structure=FOUR, border_value=1)
    open_edge = edge & ~ndimage.binary_dilation(wall, structure=EIGHT)
    open_edge &= ndimage.binary_dilation(plan.free, structure=EIGHT, iterations=2)
    labels, count = ndimage.label(open_edge, structure=EIGHT)
    regions = []
    for label in range(1, count + 1):
        rows, cols = np.nonzero(labels == label)
        span = max(np.ptp(rows), np.ptp(cols)) + 3  # the run, and the cell next to each wall end
        if span * plan.resolution < config.exit_min_m:
            continue
        (x0, y0), (x1, y1) = plan.cell_corner(np.array([rows.max(), rows.min() - 1]),
                                              np.array([cols.min(), cols.max() + 1]))
        pad = 2 * plan.resolution
        regions.append(Region(f"exit{len(regions) + 1}", np.array(
            [[x0 - pad, y0 - pad], [x1 + pad, y0 - pad], [x1 + pad, y1 + pad], [x0 - pad, y1 + pad]])))
    return regions


def _classify(plan: Floorplan, occupancy: Occupancy,
              config: ImportConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wall, free, unknown) masks; large uniform mid-grey 'free' areas count as unknown."""
    looks_unknown = np.zeros(plan.shape, dtype=bool)
    for area, _ in grey_areas(plan, occupancy, config.check):
        looks_unknown |= area
    free = occupancy.free & ~looks_unknown
    return occupancy.occupied, free, ~occupancy.occupied & ~free


def _outline(plan: Floorplan, barrier: np.ndarray, free: np.ndarray,
             config: ImportConfig) -> tuple[np.ndarray, float]:
    """The cells the barrier encloses once gaps are bridged: the narrowest bridge (from a door width up)
    under which the outline holds most of the free floor."""
    width = config.door_width_m
    while True:
        inside = _enclosed(barrier, radius=max(int(np.ceil(width / plan.resolution / 2)), 1))
        if (inside & free).sum() >= ENCLOSED_SHARE * free.sum():
            return inside, width
        if width >= config.max_opening_m:
            raise FloorplanError(
                f"the walls do not enclose the building even with gaps up to {config.max_opening_m:g} m bridged: "
                "is this a building map? Give the exits with --exit, or use --outside none")
        width = min(width * 1.5, config.max_opening_m)


def _enclosed(barrier: np.ndarray, *, radius: int) -> np.ndarray:
    """The cells the barrier encloses once its gaps up to ``2 * radius`` cells wide are bridged.

    The walls grown by ``radius`` cells close such gaps; what they do not enclose is the outside, which then
    grows back by ``radius`` steps through non-barrier cells, up to the walls and into the gaps' mouths.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    grown = cv2.dilate(barrier.astype(np.uint8), kernel).astype(bool)
    outside = ~ndimage.binary_fill_holes(grown, structure=FOUR)
    outside = ndimage.binary_dilation(outside, structure=EIGHT, iterations=radius, mask=~barrier)
    return ~outside


def _drop_specks(free: np.ndarray, resolution: float, min_m2: float) -> np.ndarray:
    labels, _ = ndimage.label(free, structure=FOUR)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return sizes[labels] * resolution**2 >= min_m2


def _region_mask(plan: Floorplan, regions: list[Region]) -> np.ndarray:
    """All cells (free or not) whose footprint overlaps one of ``regions``."""
    everything = Floorplan(free=np.ones(plan.shape, dtype=bool), resolution=plan.resolution, origin=plan.origin)
    mask = np.zeros(plan.shape, dtype=bool)
    for region in regions:
        mask |= everything.region_cells(region)
    return mask
