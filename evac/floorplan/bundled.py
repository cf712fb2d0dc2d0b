"""The floorplans bundled in ``data/floorplans``, drawn here in code.

- ``school``: a 100 m x 100 m school floor (0.5 m cells): three east-west and two
  north-south corridors, classrooms on both sides with 1.5 m doors, a gym,
  five 2 m exits A-E at the corridor ends — in the spirit of the paper's
  simulated school, but a building of its own.
- ``small``: a 24 m x 14 m floor (0.25 m cells) with one corridor, six rooms and
  two exits, for fast tests.

``python -m floorplan.bundled`` redraws the files; a test checks they match.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evac.floorplan.io import load, save
from evac.floorplan.model import Floorplan, FloorplanError
from evac.floorplan.sketch import Sketch

DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "floorplans"


def names() -> list[str]:
    """The bundled floorplans' names ("school", "small")."""
    return sorted(p.name for p in DATA_DIR.iterdir() if (p / "map.yaml").is_file())


def path(name: str) -> Path:
    """The YAML file of a bundled floorplan ("school" or "small")."""
    yaml_path = DATA_DIR / name / "map.yaml"
    if not yaml_path.is_file():
        raise FloorplanError(f"no bundled floorplan {name!r}; bundled: {names()}")
    return yaml_path


def bundled(name: str) -> Floorplan:
    """Load a bundled floorplan by name."""
    return load(path(name))


def _snap(value: float, resolution: float) -> float:
    """The nearest cell-centre coordinate, so a one-cell wall lands on exactly one cell."""
    return round((value - resolution / 2) / resolution) * resolution + resolution / 2


def _row_of_rooms(sketch: Sketch, x0: float, x1: float, y0: float, y1: float, *,
                  rooms: int, door_y: float, prefix: str) -> None:
    """Split the band [x0, x1] x [y0, y1] into rooms, each with a door in the wall at ``door_y``."""
    res = sketch.resolution
    edges = [x0] + [_snap(x0 + k * (x1 - x0) / rooms, res) for k in range(1, rooms)] + [x1]
    for k in range(1, rooms):
        sketch.wall(edges[k], y0, edges[k], y1)
    for k in range(rooms):
        centre = _snap((edges[k] + edges[k + 1]) / 2, res)
        sketch.door(f"{prefix}{k + 1}", centre, door_y, along="x")


def school(resolution: float = 0.5) -> Floorplan:
    """The bundled 100 m x 100 m school floor (drawn at ``resolution`` metres per cell; bundled at 0.5 m)."""
    res = resolution
    sketch = Sketch(width=100, height=100, resolution=res, wall=0.5)
    xs = [(0.25, 29.75), (33.25, 65.75), (69.25, 99.75)]  # blocks between the two N-S corridors
    ys = [(0.25, 19.75), (23.25, 47.75), (52.25, 76.75), (80.25, 99.75)]  # between the E-W corridors
    for j, (y0, y1) in enumerate(ys):
        for i, (x0, x1) in enumerate(xs):
            sketch.outline(x0 - 0.25, y0 - 0.25, x1 + 0.25, y1 + 0.25)
            block = f"{'SLUN'[j]}{i + 1}-"
            if j == 0 and i == 1:  # the gym: one hall, two doors onto the south corridor
                sketch.door("gym-w", _snap(x0 + 8, res), y1, along="x")
                sketch.door("gym-e", _snap(x1 - 8, res), y1, along="x")
            elif j == 0:
                _row_of_rooms(sketch, x0, x1, y0, y1, rooms=3, door_y=y1, prefix=block)
            elif j == len(ys) - 1:
                _row_of_rooms(sketch, x0, x1, y0, y1, rooms=3, door_y=y0, prefix=block)
            else:
                mid = _snap((y0 + y1) / 2, res)
                sketch.wall(x0, mid, x1, mid)
                _row_of_rooms(sketch, x0, x1, y0, mid, rooms=3, door_y=y0, prefix=block + "a")
                _row_of_rooms(sketch, x0, x1, mid, y1, rooms=3, door_y=y1, prefix=block + "b")
    sketch.exit("A", 0.0, 77.5, 0.5, 79.5)
    sketch.exit("B", 0.0, 20.5, 0.5, 22.5)
    sketch.exit("C", 99.5, 77.5, 100.0, 79.5)
    sketch.exit("D", 66.5, 0.0, 68.5, 0.5)
    sketch.exit("E", 30.5, 0.0, 32.5, 0.5)
    return sketch.finish("school")


def small() -> Floorplan:
    """The bundled 24 m x 14 m floor for fast tests."""
    res = 0.25
    sketch = Sketch(width=24, height=14, resolution=res, wall=0.25)
    south, north = _snap(5.9, res), _snap(8.6, res)  # corridor walls; corridor y 6.0-8.5
    sketch.wall(0.125, south, 23.875, south)
    sketch.wall(0.125, north, 23.875, north)
    _row_of_rooms(sketch, 0.125, 23.875, 0.125, south, rooms=3, door_y=south, prefix="S")
    _row_of_rooms(sketch, 0.125, 23.875, north, 13.875, rooms=3, door_y=north, prefix="N")
    sketch.exit("W", 0.0, 6.5, 0.25, 8.0)
    sketch.exit("E", 23.75, 6.5, 24.0, 8.0)
    return sketch.finish("small")


DESIGNS = {"school": school, "small": small}


def write_all(root: Path = DATA_DIR) -> list[Path]:
    """Draw every bundled floorplan into ``root/<name>/map.yaml``."""
    return [save(design(), root / name / "map.yaml") for name, design in DESIGNS.items()]


if __name__ == "__main__":
    for written in write_all():
        plan = load(written)
        print(f"{written}: {plan.shape[1]}x{plan.shape[0]} cells, {plan.free_area_m2:.0f} m2 free, "
              f"exits {plan.exit_names()}, {len(plan.doors)} doors, {np.count_nonzero(plan.free)} free cells")
