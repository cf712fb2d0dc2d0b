"""Floorplan checks: the problems of a map that would make routes wrong, with their positions.

Real maps (SLAM occupancy grids, edited images) leak: unknown space whose grey the thresholds call free,
gaps in walls to the outside, free specks nobody can reach. :func:`check` finds them; ``evac floorplan
check`` prints them, and ``evac route`` / ``evac serve`` refuse a floorplan that leaks
(:func:`refuse_leaks`) unless told otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from evac.floorplan.io import Occupancy
from evac.floorplan.model import Floorplan, FloorplanError

FOUR = ndimage.generate_binary_structure(2, 1)
"""4-connectivity: the routing grid's 8-connected moves never cut a wall corner, so free areas connect 4-wise."""
EIGHT = ndimage.generate_binary_structure(2, 2)


class Kind(str, Enum):
    """What a problem is."""

    LEAK = "leak"  # free space connected to the image border away from the exits: the outside, or a wall gap
    UNKNOWN_AS_FREE = "unknown_as_free"  # a large uniform mid-grey area that the thresholds classify as free
    NO_EXITS = "no_exits"  # the file names no exits
    EXIT_OFF_FLOOR = "exit_off_floor"  # an exit that touches no free cell
    UNREACHABLE = "unreachable"  # free cells from which no exit can be reached
    THIN_WALL = "thin_wall"  # a wall thinner than a cell: free cells touch at a corner across it


BLOCKING = frozenset({Kind.LEAK, Kind.UNKNOWN_AS_FREE, Kind.NO_EXITS, Kind.EXIT_OFF_FLOOR})
"""Kinds that make routes wrong (``evac floorplan check`` exits with 1). Unreachable specks (free cells
enclosed by furniture) and thin walls are reported but routes on the rest of the floor are right."""


class FloorplanLeakError(FloorplanError):
    """A floorplan whose walkable space leaks to the outside."""


@dataclass(frozen=True, kw_only=True)
class CheckConfig:
    """Thresholds of the checks.

    Attributes:
        grey_min_p_occupied: a free cell at least this occupancy probability (grey at most 255 * (1 - p),
            242 by default) counts as mid-grey, not white. ROS maps draw free as 254/255; the authors' real
            map's unknown grey is 215/216 (p = 0.15), which its ``free_thresh 0.196`` classifies as free.
        grey_uniform_levels: a mid-grey cell whose 3x3 neighbourhood spans at most this many grey levels
            is uniform (unknown space is painted flat; anti-aliased wall edges are not).
        grey_min_area_m2: a mid-grey area with at least this much uniform inside is reported (1 m2: larger than any
            anti-aliased wall edge of the real map, smaller than any unknown region of it).
        thin_wall_min_m: a wall (8-connected wall cells) counts when its cells, laid in a line, are at least
            this long (m); shorter ones are furniture points of a SLAM scan.
        max_listed: at most this many problems of one kind are listed (the count says how many there are).
    """

    grey_min_p_occupied: float = 0.05
    grey_uniform_levels: int = 2
    grey_min_area_m2: float = 1.0
    thin_wall_min_m: float = 1.0
    max_listed: int = 50


@dataclass(frozen=True)
class Problem:
    """One problem of a floorplan.

    Attributes:
        kind: what it is.
        detail: a sentence for the user, with sizes.
        where: world (x, y) metres of a representative cell.
        cells: how many grid cells it covers.
    """

    kind: Kind
    detail: str
    where: tuple[float, float]
    cells: int = 0

    @property
    def blocking(self) -> bool:
        """True when it makes routes wrong."""
        return self.kind in BLOCKING

    def to_json(self) -> dict[str, Any]:
        """``{"kind", "detail", "where": [x, y], "cells", "blocking"}``."""
        return {"kind": self.kind.value, "detail": self.detail, "where": [round(v, 3) for v in self.where],
                "cells": self.cells, "blocking": self.blocking}


def check(plan: Floorplan, occupancy: Occupancy | None = None, *,
          config: CheckConfig = CheckConfig()) -> list[Problem]:
    """Every problem of ``plan``: leaks, unknown grey read as free (needs ``occupancy``), exits, reachability,
    walls thinner than a cell; the largest of each kind first."""
    problems = leaks(plan)
    if occupancy is not None:
        problems += unknown_as_free(plan, occupancy, config)
    problems += exit_problems(plan)
    if plan.exits:
        problems += unreachable(plan)
    problems += thin_walls(plan, config)
    return problems


def leaks(plan: Floorplan) -> list[Problem]:
    """Free areas (4-connected) that reach the image border at cells outside every exit."""
    labels, _ = ndimage.label(plan.free, structure=FOUR)
    border = np.zeros(plan.shape, dtype=bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    at_exit = plan.exit_mask() >= 0
    problems = []
    for label in np.unique(labels[border & plan.free & ~at_exit]):
        area = labels == label
        touching = area & border & ~at_exit
        problems.append(Problem(
            Kind.LEAK, f"free area of {_m2(plan, area)} reaches the edge of the map along "
            f"{touching.sum() * plan.resolution:.1f} m: walkable space outside the building, or a gap in its "
            "outer wall", _where(plan, touching), int(area.sum())))
    return _largest_first(problems)


def unknown_as_free(plan: Floorplan, occupancy: Occupancy, config: CheckConfig = CheckConfig()) -> list[Problem]:
    """Large uniform mid-grey areas that the thresholds classify as free (unknown space, as SLAM paints it)."""
    problems = [Problem(
        Kind.UNKNOWN_AS_FREE, f"uniform grey {level:.0f} over {_m2(plan, area)} is classified free "
        f"(occupancy {1 - level / 255:.3f} < free_thresh): it looks like unknown space; import the map "
        "with 'evac floorplan import' (--unknown-as wall) or raise free_thresh above it",
        _where(plan, area), int(area.sum())) for area, level in grey_areas(plan, occupancy, config)]
    return _largest_first(problems)


def grey_areas(plan: Floorplan, occupancy: Occupancy,
               config: CheckConfig = CheckConfig()) -> list[tuple[np.ndarray, float]]:
    """The large uniform mid-grey areas classified free, each as (cell mask, grey level)."""
    grey = occupancy.grey
    mid = occupancy.free & (occupancy.p_occupied >= config.grey_min_p_occupied)
    spread = ndimage.maximum_filter(grey, size=3) - ndimage.minimum_filter(grey, size=3)
    uniform = mid & (spread <= config.grey_uniform_levels)
    labels, count = ndimage.label(mid, structure=FOUR)
    core_cells = np.bincount(labels[uniform], minlength=count + 1)
    areas = []
    for label in np.flatnonzero(core_cells >= config.grey_min_area_m2 / plan.resolution**2):
        level = float(np.median(grey[uniform & (labels == label)]))
        areas.append(((labels == label) & (np.abs(grey - level) <= config.grey_uniform_levels), level))
    return areas


def exit_problems(plan: Floorplan) -> list[Problem]:
    """No exits at all, or exits that touch no free cell."""
    if not plan.exits:
        rows, cols = plan.shape
        return [Problem(Kind.NO_EXITS, "the floorplan names no exits: add 'exits:' entries {name, rect} or "
                        "import it with 'evac floorplan import --exit NAME:x0,y0,x1,y1'",
                        _xy(plan, rows // 2, cols // 2))]
    problems = []
    for region in plan.exits:
        if not plan.region_cells(region).any():
            x0, y0, x1, y1 = region.bounds
            problems.append(Problem(Kind.EXIT_OFF_FLOOR, f"exit {region.name!r} [{x0:g}, {y0:g}, {x1:g}, {y1:g}] "
                                    "touches no free cell", tuple(float(v) for v in region.centre)))
    return problems


def unreachable(plan: Floorplan) -> list[Problem]:
    """Free areas (4-connected) that contain no exit cell."""
    labels, _ = ndimage.label(plan.free, structure=FOUR)
    reached = np.unique(labels[plan.exit_mask() >= 0])
    problems = []
    for label in np.setdiff1d(np.unique(labels[plan.free]), reached):
        area = labels == label
        problems.append(Problem(Kind.UNREACHABLE, f"free area of {_m2(plan, area)} cannot reach any exit",
                                _where(plan, area), int(area.sum())))
    return _largest_first(problems)


def thin_walls(plan: Floorplan, config: CheckConfig = CheckConfig()) -> list[Problem]:
    """Walls thinner than a cell: two free cells touching at a corner across two wall cells (a one-pixel
    diagonal wall). Routes do not cut wall corners, so the wall holds, but it is a drawing problem: any coarser
    grid or corner-cutting planner walks through it. Only walls at least ``config.thin_wall_min_m`` long
    count (small obstacles are not walls)."""
    free = plan.free
    wall = ~free
    falling = free[:-1, :-1] & free[1:, 1:] & wall[:-1, 1:] & wall[1:, :-1]  # free at top-left and bottom-right
    rising = free[:-1, 1:] & free[1:, :-1] & wall[:-1, :-1] & wall[1:, 1:]
    crossing = np.zeros(plan.shape, dtype=bool)
    for pattern, (top, left) in ((falling, (0, 1)), (falling, (1, 0)), (rising, (0, 0)), (rising, (1, 1))):
        crossing[top : top + pattern.shape[0], left : left + pattern.shape[1]] |= pattern
    walls, _ = ndimage.label(wall, structure=EIGHT)
    long_walls = np.bincount(walls.ravel()) * plan.resolution >= config.thin_wall_min_m
    crossing &= long_walls[walls] & wall
    labels, count = ndimage.label(crossing, structure=EIGHT)
    problems = [Problem(Kind.THIN_WALL, f"wall thinner than a cell ({plan.resolution:g} m): free cells touch at "
                        f"a corner across it ({(labels == label).sum()} wall cells)",
                        _where(plan, labels == label), int((labels == label).sum()))
                for label in range(1, count + 1)]
    return _largest_first(problems)


def refuse_leaks(plan: Floorplan) -> None:
    """Raise when the walkable space of ``plan`` leaks to the outside (what ``evac route``/``serve`` refuse).

    Raises:
        FloorplanLeakError: naming the largest leak and its position.
    """
    found = leaks(plan)
    if found:
        x, y = found[0].where
        raise FloorplanLeakError(
            f"{plan.name}: {found[0].detail}, at ({x:.2f}, {y:.2f}) m ({len(found)} leak(s)); routes would run "
            "outside the building. See 'evac floorplan check', fix it with 'evac floorplan import', or pass "
            "--allow-leaks")


def summary(problems: list[Problem], *, config: CheckConfig = CheckConfig()) -> list[str]:
    """Text lines: one per problem (at most ``config.max_listed`` per kind), then a count."""
    lines, shown = [], dict.fromkeys(Kind, 0)
    for problem in problems:
        shown[problem.kind] += 1
        if shown[problem.kind] <= config.max_listed:
            x, y = problem.where
            mark = "error" if problem.blocking else "warning"
            lines.append(f"{mark}: {problem.kind.value} at ({x:.2f}, {y:.2f}): {problem.detail}")
    for kind, count in shown.items():
        if count > config.max_listed:
            lines.append(f"... and {count - config.max_listed} more {kind.value}")
    blocking = sum(p.blocking for p in problems)
    lines.append(f"{len(problems)} problem(s), {blocking} that make routes wrong" if problems else "no problems")
    return lines


def plot(plan: Floorplan, problems: list[Problem], out: str | Path, occupancy: Occupancy | None = None) -> Path:
    """A picture of the check: free white, walls black, unknown grey, exits green, doors blue, problems red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    image = np.where(plan.free, 1.0, 0.0)
    if occupancy is not None:
        image[occupancy.unknown] = 0.75
    width, height = plan.size_m
    fig, ax = plt.subplots(figsize=(8, 8 * height / width))
    ax.imshow(image, cmap="gray", vmin=0, vmax=1, extent=plan.extent, interpolation="nearest")
    for regions, colour in ((plan.exits, "tab:green"), (plan.doors, "tab:blue")):
        for region in regions:
            ax.add_patch(Polygon(region.polygon, closed=True, facecolor=colour, alpha=0.6, edgecolor=colour))
            ax.annotate(region.name, region.centre, color=colour, fontsize=8, ha="center")
    for problem in problems:
        colour = "red" if problem.blocking else "orange"
        ax.plot(*problem.where, "x", color=colour, markersize=10, mew=2)
        ax.annotate(problem.kind.value, problem.where, color=colour, fontsize=7, xytext=(4, 4),
                    textcoords="offset points")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{plan.name}: {len(problems)} problem(s)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def _m2(plan: Floorplan, area: np.ndarray) -> str:
    return f"{area.sum() * plan.resolution**2:.1f} m2"


def _where(plan: Floorplan, cells: np.ndarray) -> tuple[float, float]:
    """The cell of ``cells`` nearest their mean, in world metres."""
    rows, cols = np.nonzero(cells)
    nearest = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
    return _xy(plan, rows[nearest], cols[nearest])


def _xy(plan: Floorplan, row: int, col: int) -> tuple[float, float]:
    x, y = plan.cell_to_world(np.array(row), np.array(col))
    return float(x), float(y)


def _largest_first(problems: list[Problem]) -> list[Problem]:
    return sorted(problems, key=lambda p: -p.cells)
