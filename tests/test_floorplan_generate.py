"""Generated test floors: they load, every free cell reaches an exit, doors and exits sit in walls,
the same kind and seed give the same floor."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from evac import cli, floorplan
from evac.floorplan.check import check
from evac.floorplan.generate import KINDS, FloorKind, generate
from evac.floorplan.model import FloorplanError, room_labels

SEEDS = range(4)


def _openings(plan: floorplan.Floorplan) -> np.ndarray:
    mask = np.zeros(plan.shape, dtype=bool)
    for region in [*plan.doors, *plan.exits]:
        mask |= plan.region_cells(region)
    return mask


@pytest.mark.parametrize("kind", list(FloorKind))
def test_generated_floors_save_load_and_every_cell_reaches_an_exit(kind, tmp_path):
    for seed in SEEDS:
        plan = generate(kind, seed)
        loaded = floorplan.load(floorplan.save(plan, tmp_path / f"{seed}" / "map.yaml"))
        assert loaded.checksum() == plan.checksum()
        labels, count = ndimage.label(loaded.free)
        assert count == 1, "the free floor is one connected area"
        assert (loaded.exit_mask() >= 0).any()
        low, high = KINDS[FloorKind(kind)].exits
        assert low <= len(loaded.exits) <= high


@pytest.mark.parametrize("kind", list(FloorKind))
def test_doors_and_exits_are_openings_in_walls(kind):
    for seed in SEEDS:
        plan = generate(kind, seed)
        rows, cols = plan.shape
        for region in plan.exits:  # in the outer wall: on the grid's border, free
            cells = plan.region_cells(region)
            rr, cc = np.nonzero(cells)
            assert len(rr) >= 4, region.name  # at least 1 m wide
            assert (rr.min() == 0) or (rr.max() == rows - 1) or (cc.min() == 0) or (cc.max() == cols - 1)
        for region in plan.doors:  # in a one-cell wall: walls at both ends, floor on both sides
            row, col = plan.world_to_cell(region.centre[None])
            cells = np.flatnonzero(plan.region_cells(region)[row[0]])
            assert len(cells) == round(1.5 / plan.resolution), region.name
            assert not plan.free[row[0], cells.min() - 1] and not plan.free[row[0], cells.max() + 1]
            assert plan.free[row[0] - 1, cells].all() and plan.free[row[0] + 1, cells].all()
        # shutting the doors splits the floor into rooms, and every room has a door or an exit
        rooms = room_labels(plan, _openings(plan))
        assert rooms.max() + 1 == len(plan.doors) - _halls(plan) + 1
        near_opening = ndimage.binary_dilation(_openings(plan))
        assert set(np.unique(rooms[near_opening & (rooms >= 0)])) == set(range(rooms.max() + 1))


def _halls(plan: floorplan.Floorplan) -> int:
    """Halls have two doors (named ...a, ...b): one room per pair."""
    return sum(region.name.endswith("b") for region in plan.doors)


def test_rooms_vary_in_size_and_halls_are_large():
    plan = generate("mixed", 1)
    rooms = room_labels(plan, _openings(plan))
    areas = np.bincount(rooms[rooms >= 0]) * plan.resolution**2
    assert areas.min() >= 3.0 * 3.0 * 0.8  # no room below ~3 m x 3 m
    assert areas.max() > 3 * areas.min()
    assert len(np.unique(np.round(areas))) > len(areas) // 2  # many different sizes


def test_the_same_seed_gives_the_same_floor_and_seeds_differ():
    assert generate("office", 7).checksum() == generate("office", 7).checksum()
    checksums = {generate(kind, seed).checksum() for kind in FloorKind for seed in SEEDS}
    assert len(checksums) == len(FloorKind) * len(SEEDS)


def test_unknown_kind_is_refused_and_generated_floors_pass_the_floorplan_check():
    with pytest.raises(FloorplanError, match="unknown floor kind"):
        generate("castle", 0)
    for kind in FloorKind:
        assert check(generate(kind, 5)) == []


def test_cli_generate_writes_a_loadable_floor(tmp_path, capsys):
    assert cli.main(["floorplan", "generate", "--kind", "hall", "--seed", "3", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    plan = floorplan.load(tmp_path / "map.yaml")
    assert summary["checksum"] == plan.checksum() == generate("hall", 3).checksum()
    assert summary["exits"] == plan.exit_names()
