"""The floorplan model: loading, cell/world conversion, validation errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from evac import floorplan
from evac.floorplan.bundled import DESIGNS, DATA_DIR, write_all
from evac.floorplan.model import FloorplanError


def test_paper_map_exits_match_the_authors_goal_cells(paper_plan):
    raw = yaml.safe_load(Path(paper_plan.source).read_text())
    for exit_spec, region in zip(raw["exits"], paper_plan.exits):
        col, row = exit_spec["paper_cell"]
        assert paper_plan.region_cells(region)[row, col], region.name


def test_cell_world_round_trip_flips_y(small_plan):
    rows, cols = small_plan.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    xy = small_plan.cell_to_world(rr, cc)
    back_r, back_c = small_plan.world_to_cell(xy)
    assert np.array_equal(back_r, rr) and np.array_equal(back_c, cc)
    # row 0 is the top of the image: the largest y
    assert xy[0, 0, 1] == pytest.approx(small_plan.size_m[1] - small_plan.resolution / 2)


def test_bundled_files_match_their_designs(tmp_path):
    for written in write_all(tmp_path):
        name = written.parent.name
        fresh = floorplan.load(written)
        stored = floorplan.load(DATA_DIR / name / "map.yaml")
        assert np.array_equal(fresh.free, stored.free), name
        assert fresh.exit_names() == stored.exit_names()
    assert set(DESIGNS) == {"school", "small"}


def test_school_has_five_exits_and_most_floor_reaches_them(school_plan):
    assert len(school_plan.exits) >= 5
    assert school_plan.size_m == (100.0, 100.0)
    assert len(school_plan.doors) > 40


def _copy(plan_path: Path, tmp_path: Path, edit) -> Path:
    target = tmp_path / "plan"
    shutil.copytree(plan_path.parent, target)
    spec = yaml.safe_load((target / "map.yaml").read_text())
    edit(spec)
    (target / "map.yaml").write_text(yaml.safe_dump(spec))
    return target / "map.yaml"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.update(image="missing.png"), "image not found"),
        (lambda s: s.update(colour="red"), "unknown key"),
        (lambda s: s["exits"].append({"name": "Z", "rect": [500, 500, 501, 501]}), "outside the map"),
        (lambda s: s["exits"].append({"name": "Z", "rect": [0.0, 0.0, 0.2, 0.2]}), "does not touch any free"),
        (lambda s: s.update(resolution=-1), "resolution must be positive"),
        (lambda s: s["exits"].__setitem__(0, {"name": "W"}), "needs a rect or a polygon"),
        (lambda s: s.pop("exits"), "missing key"),
    ],
)
def test_bad_floorplans_get_specific_errors(small_plan, tmp_path, edit, message):
    bad = _copy(Path(small_plan.source), tmp_path, edit)
    with pytest.raises(FloorplanError, match=message):
        floorplan.load(bad)


def test_exit_in_a_closed_room_is_unreachable(small_plan, tmp_path):
    sealed = floorplan.Floorplan(free=small_plan.free.copy(), resolution=small_plan.resolution,
                                 exits=[floorplan.Region("X", np.array([[1, 1], [2, 1], [2, 2], [1, 2]]))])
    door = next(d for d in small_plan.doors if d.name == "S1")
    sealed.free[small_plan.region_cells(door)] = False
    written = floorplan.save(sealed, tmp_path / "sealed.yaml")
    with pytest.raises(FloorplanError, match="unreachable from most of the floor"):
        floorplan.load(written)


def test_not_yaml_is_a_clear_error(tmp_path):
    bad = tmp_path / "map.yaml"
    bad.write_text("image: [unclosed")
    with pytest.raises(FloorplanError, match="not valid YAML"):
        floorplan.load(bad)
