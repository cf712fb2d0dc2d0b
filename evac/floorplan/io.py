"""Reading and writing floorplans in ROS map_server YAML, extended with exits and doors.

A file looks like::

    image: map.png
    resolution: 0.5            # metres per pixel
    origin: [0.0, 0.0, 0.0]    # world pose of the lower-left pixel
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196
    mode: trinary
    exits:
      - {name: A, rect: [xmin, ymin, xmax, ymax]}
      - {name: B, polygon: [[x, y], [x, y], [x, y]]}
    doors:
      - {name: d1, rect: [xmin, ymin, xmax, ymax]}
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from scipy import ndimage

from evac.floorplan.model import Floorplan, FloorplanError, Region

TOP_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode",
            "exits", "doors", "name"}
REQUIRED_KEYS = {"image", "resolution", "origin", "exits"}
REGION_KEYS = {"name", "rect", "polygon", "paper_cell"}  # paper_cell: informational only
MIN_REACHABLE_FRACTION = 0.5
"""An exit whose connected floor is smaller than this share of all free floor is unreachable."""


@dataclass(frozen=True)
class Occupancy:
    """A map image read with its YAML's map_server thresholds.

    Attributes:
        grey: (rows, cols) float grey level 0..255 (colour channels averaged, as map_server does).
        p_occupied: (rows, cols) occupancy probability in [0, 1] (``negate`` applied).
        free: cells below ``free_thresh`` (walkable).
        occupied: cells above ``occupied_thresh`` (walls); the rest is unknown.
    """

    grey: np.ndarray
    p_occupied: np.ndarray
    free: np.ndarray
    occupied: np.ndarray

    @property
    def unknown(self) -> np.ndarray:
        """Cells neither free nor occupied."""
        return ~self.free & ~self.occupied


def load(yaml_path: str | Path) -> Floorplan:
    """Load and validate a floorplan YAML file.

    Raises:
        FloorplanError: with a specific message for any problem in the file.
    """
    plan, _ = read(yaml_path, require_exits=True)
    validate(plan)
    return plan


def read(yaml_path: str | Path, *, require_exits: bool = False) -> tuple[Floorplan, Occupancy]:
    """Read a map_server YAML (exits optional unless ``require_exits``) without validating the floor.

    Returns:
        The floorplan and the occupancy read from its image (for :mod:`evac.floorplan.check`).
    """
    path = Path(yaml_path)
    spec = _read_yaml(path)
    _check_keys(spec, path, required=REQUIRED_KEYS if require_exits else REQUIRED_KEYS - {"exits"})
    occupancy = read_occupancy(path.parent / str(spec["image"]), spec)
    plan = Floorplan(
        free=occupancy.free,
        resolution=_positive_float(spec["resolution"], "resolution"),
        origin=_origin(spec["origin"]),
        exits=_regions(spec.get("exits") or [], "exits"),
        doors=_regions(spec.get("doors") or [], "doors"),
        name=str(spec.get("name", path.stem if path.stem != "map" else path.parent.name)),
        source=path,
    )
    return plan, occupancy


def save(plan: Floorplan, yaml_path: str | Path) -> Path:
    """Write ``plan`` as YAML plus a PNG beside it (black = wall, white = free)."""
    path = Path(yaml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image_name = path.with_suffix(".png").name
    cv2.imwrite(str(path.parent / image_name), np.where(plan.free, 255, 0).astype(np.uint8))
    spec: dict[str, Any] = {
        "name": plan.name,
        "image": image_name,
        "resolution": plan.resolution,
        "origin": [float(plan.origin[0]), float(plan.origin[1]), 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
        "exits": [_region_spec(r) for r in plan.exits],
    }
    if plan.doors:
        spec["doors"] = [_region_spec(r) for r in plan.doors]
    path.write_text(yaml.safe_dump(spec, sort_keys=False, default_flow_style=None))
    return path


def validate(plan: Floorplan) -> None:
    """Check that exits lie on the map, touch free floor and can be reached from most of it."""
    if not plan.free.any():
        raise FloorplanError("the floorplan has no free (walkable) cells")
    if not plan.exits:
        raise FloorplanError("the floorplan names no exits")
    names = plan.exit_names()
    if len(set(names)) != len(names):
        raise FloorplanError(f"exit names must be unique, got {names}")
    xmin, xmax, ymin, ymax = plan.extent
    # 4-connectivity equals 8-connected moves that may not cut wall corners.
    components, _ = ndimage.label(plan.free)
    sizes = np.bincount(components.ravel())
    sizes[0] = 0
    total_free = plan.free.sum()
    reached = np.zeros(len(sizes), dtype=bool)
    for region in plan.exits:
        bx0, by0, bx1, by1 = region.bounds
        if bx1 < xmin or bx0 > xmax or by1 < ymin or by0 > ymax:
            raise FloorplanError(
                f"exit {region.name!r} at [{bx0:g}, {by0:g}, {bx1:g}, {by1:g}] lies outside the map "
                f"(x {xmin:g}..{xmax:g}, y {ymin:g}..{ymax:g})"
            )
        cells = plan.region_cells(region)
        if not cells.any():
            raise FloorplanError(f"exit {region.name!r} does not touch any free cell")
        labels = np.unique(components[cells])
        if sizes[labels].max() < MIN_REACHABLE_FRACTION * total_free:
            raise FloorplanError(
                f"exit {region.name!r} is unreachable from most of the floor "
                f"(its connected area is {sizes[labels].max() / total_free:.0%} of the free floor)"
            )
        reached[labels] = True
    if sizes[reached].sum() < MIN_REACHABLE_FRACTION * total_free:
        raise FloorplanError("most of the free floor cannot reach any exit")


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FloorplanError(f"floorplan file not found: {path}")
    try:
        spec = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise FloorplanError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(spec, dict):
        raise FloorplanError(f"{path}: expected a mapping of keys, got {type(spec).__name__}")
    return spec


def _check_keys(spec: dict[str, Any], path: Path, *, required: set[str]) -> None:
    unknown = set(spec) - TOP_KEYS
    if unknown:
        raise FloorplanError(f"{path}: unknown key(s) {sorted(unknown)}; allowed: {sorted(TOP_KEYS)}")
    missing = required - set(spec)
    if missing:
        raise FloorplanError(f"{path}: missing key(s) {sorted(missing)}")


def read_image(image_path: Path) -> np.ndarray:
    """Grey levels 0..255 (float) of a map image: PGM P5/P6, PNG, ...; colour channels averaged as map_server does."""
    if not image_path.is_file():
        raise FloorplanError(f"floorplan image not found: {image_path}")
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise FloorplanError(f"cannot decode floorplan image {image_path}")
    if image.ndim == 3:
        image = image[..., :3].mean(axis=2)
    if image.dtype == np.uint16:
        image = image / 257.0
    return image.astype(float)


def read_occupancy(image_path: Path, spec: dict[str, Any]) -> Occupancy:
    """The image classified with map_server's trinary/scale thresholds of ``spec``."""
    grey = read_image(image_path)
    mode = spec.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise FloorplanError(f"unsupported mode {mode!r}: use trinary or scale")
    occupied_thresh = _fraction(spec.get("occupied_thresh", 0.65), "occupied_thresh")
    free_thresh = _fraction(spec.get("free_thresh", 0.196), "free_thresh")
    value = grey / 255.0
    p_occupied = value if int(spec.get("negate", 0)) else 1.0 - value
    free = p_occupied < free_thresh
    occupied = p_occupied > occupied_thresh
    if not occupied.any() and free.all():
        raise FloorplanError(f"{image_path}: the image has no walls at all")
    return Occupancy(grey=grey, p_occupied=p_occupied, free=free, occupied=occupied)


def _regions(items: Any, key: str) -> list[Region]:
    if not isinstance(items, list):
        raise FloorplanError(f"{key!r} must be a list of {{name, rect|polygon}} entries")
    return [_region(item, key, i) for i, item in enumerate(items)]


def _region(item: Any, key: str, index: int) -> Region:
    where = f"{key}[{index}]"
    if not isinstance(item, dict):
        raise FloorplanError(f"{where} must be a mapping with name and rect or polygon")
    unknown = set(item) - REGION_KEYS
    if unknown:
        raise FloorplanError(f"{where}: unknown key(s) {sorted(unknown)}")
    name = str(item.get("name", f"{key[:-1]}{index}"))
    if "rect" in item:
        rect = _numbers(item["rect"], f"{where}.rect", 4)
        x0, y0, x1, y1 = rect
        if x1 <= x0 or y1 <= y0:
            raise FloorplanError(f"{where}.rect must be [xmin, ymin, xmax, ymax] with xmax > xmin, ymax > ymin")
        polygon = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    elif "polygon" in item:
        try:
            polygon = np.asarray(item["polygon"], dtype=float)
        except (TypeError, ValueError):
            raise FloorplanError(f"{where}.polygon must be a list of [x, y] points") from None
        if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3 or not np.isfinite(polygon).all():
            raise FloorplanError(f"{where}.polygon must be at least three finite [x, y] points")
    else:
        raise FloorplanError(f"{where} ({name}) needs a rect or a polygon")
    return Region(name=name, polygon=polygon)


def _region_spec(region: Region) -> dict[str, Any]:
    x0, y0, x1, y1 = region.bounds
    rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    if region.polygon.shape == rect.shape and np.allclose(region.polygon, rect):
        return {"name": region.name, "rect": [x0, y0, x1, y1]}
    return {"name": region.name, "polygon": region.polygon.tolist()}


def _numbers(value: Any, what: str, count: int) -> list[float]:
    try:
        numbers = [float(v) for v in value]
    except (TypeError, ValueError):
        raise FloorplanError(f"{what} must be a list of {count} numbers, got {value!r}") from None
    if len(numbers) != count or not np.isfinite(numbers).all():
        raise FloorplanError(f"{what} must be a list of {count} finite numbers, got {value!r}")
    return numbers


def _positive_float(value: Any, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise FloorplanError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(number) or number <= 0:
        raise FloorplanError(f"{what} must be positive, got {value!r}")
    return number


def _fraction(value: Any, what: str) -> float:
    number = _positive_float(value, what)
    if number > 1:
        raise FloorplanError(f"{what} must lie in (0, 1], got {value!r}")
    return number


def _origin(value: Any) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) not in (2, 3):
        raise FloorplanError(f"origin must be [x, y, yaw], got {value!r}")
    x, y, *yaw = _numbers(value, "origin", len(value))
    if yaw and abs(yaw[0]) > 1e-9:
        raise FloorplanError("origin yaw must be 0: rotated maps are not supported")
    return x, y
