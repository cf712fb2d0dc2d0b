"""Floorplan checks: each problem found at its position; route and serve refuse leaking floorplans."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from evac import floorplan
from evac.cli import main
from evac.floorplan import check
from evac.floorplan.check import FloorplanLeakError, Kind
from evac.floorplan.model import Floorplan, Region

RES = 0.5


def box(rows: int = 12, cols: int = 16) -> np.ndarray:
    """A room with a one-cell wall all round."""
    free = np.zeros((rows, cols), dtype=bool)
    free[1:-1, 1:-1] = True
    return free


def plan_of(free: np.ndarray, exits: list[Region] | None = None) -> Floorplan:
    """Grid ``free`` at 0.5 m from the origin; by default one exit over the top-left inner cell."""
    if exits is None:
        exits = [Region("A", np.array([[0.5, 5.0], [1.0, 5.0], [1.0, 5.5], [0.5, 5.5]]))]
    return Floorplan(free=free, resolution=RES, origin=(0.0, 0.0), exits=exits, name="t")


def kinds(problems) -> list[Kind]:
    return [p.kind for p in problems]


def test_a_closed_room_with_an_exit_has_no_problems():
    assert check.check(plan_of(box())) == []


def test_a_gap_in_the_outer_wall_is_a_leak_at_the_gap():
    free = box()
    free[6, -1] = True  # right wall, row 6
    problems = check.check(plan_of(free))
    assert kinds(problems) == [Kind.LEAK] and problems[0].blocking
    assert problems[0].where == pytest.approx((15 * RES + RES / 2, (11 - 6) * RES + RES / 2))
    with pytest.raises(FloorplanLeakError, match="allow-leaks"):
        check.refuse_leaks(plan_of(free))


def test_free_at_the_edge_inside_an_exit_is_no_leak():
    free = box()
    free[6, -1] = True
    exit_at_gap = Region("B", np.array([[7.5, 2.5], [8.0, 2.5], [8.0, 3.0], [7.5, 3.0]]))
    assert check.check(plan_of(free, [exit_at_gap])) == []


def test_an_enclosed_room_is_unreachable_at_its_centre_and_does_not_block():
    free = box()
    free[3:8, 9] = False  # a closed 3x3 room in rows 4..6, cols 10..12
    free[3, 9:14] = free[7, 9:14] = False
    free[3:8, 13] = False
    problems = check.check(plan_of(free))
    assert kinds(problems) == [Kind.UNREACHABLE] and not problems[0].blocking
    assert problems[0].cells == 9
    assert problems[0].where == pytest.approx((11 * RES + RES / 2, (11 - 5) * RES + RES / 2))


def test_an_exit_on_a_wall_touches_no_floor_and_no_exits_is_reported():
    wall_exit = Region("W", np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]]))
    assert kinds(check.check(plan_of(box(), [wall_exit]))) == [Kind.EXIT_OFF_FLOOR, Kind.UNREACHABLE]
    assert kinds(check.check(plan_of(box(), []))) == [Kind.NO_EXITS]


def test_a_diagonal_one_pixel_wall_is_thinner_than_a_cell():
    free = box(20, 20)
    for i in range(3, 15):
        free[i, i] = False  # a 12-cell diagonal wall: 6 m at 0.5 m
    problems = check.check(plan_of(free))
    assert kinds(problems) == [Kind.THIN_WALL] and not problems[0].blocking
    assert problems[0].cells == 12
    speck = box(20, 20)
    speck[5, 5] = speck[6, 6] = False  # two obstacle points, 0.1 m at 0.05 m per cell: not a wall
    assert check.thin_walls(Floorplan(free=speck, resolution=0.05)) == []


def write_map(tmp_path, image: np.ndarray, exits=None) -> str:
    cv2.imwrite(str(tmp_path / "m.png"), image)
    spec = {"image": "m.png", "resolution": RES, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196}
    if exits is not None:
        spec["exits"] = exits
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(spec))
    return str(tmp_path / "m.yaml")


def test_uniform_mid_grey_classified_free_looks_unknown(tmp_path):
    image = np.where(box(20, 20), 255, 0).astype(np.uint8)
    image[2:10, 2:10] = 216  # 16 m2 of flat grey inside, p_occupied 0.153 < free_thresh
    image[12:18, 12:18] = 205  # map_server's own unknown (p 0.196): not free, not reported
    plan, occupancy = floorplan.read(write_map(tmp_path, image))
    problems = check.unknown_as_free(plan, occupancy)
    assert len(problems) == 1 and problems[0].cells == 64
    x, y = problems[0].where
    assert 1.0 <= x <= 5.0 and 5.0 <= y <= 9.0


def test_cli_check_json_and_exit_code(tmp_path, capsys):
    good = write_map(tmp_path, np.where(box(), 255, 0).astype(np.uint8), exits=[{"name": "A", "rect": [0.5, 5, 1, 5.5]}])
    assert main(["floorplan", "check", "--floorplan", good, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["problems"] == []
    leaky = np.where(box(), 255, 0).astype(np.uint8)
    leaky[6, -1] = 255
    path = write_map(tmp_path, leaky, exits=[{"name": "A", "rect": [0.5, 5, 1, 5.5]}])
    plot = tmp_path / "check.png"
    assert main(["floorplan", "check", "--floorplan", path, "--plot", str(plot)]) == 1
    assert "error: leak at (7.75, 2.75)" in capsys.readouterr().out
    assert cv2.imread(str(plot)) is not None


def test_route_and_serve_refuse_a_leaking_floorplan_unless_allowed(tmp_path, capsys):
    from evac.server.config import ServerConfig
    from evac.server.service import EvacService

    leaky = np.where(box(), 255, 0).astype(np.uint8)
    leaky[6, -1] = 255
    path = write_map(tmp_path, leaky, exits=[{"name": "A", "rect": [0.5, 5, 1, 5.5]}])
    (tmp_path / "agents.csv").write_text("x,y\n3,3\n")
    route = ["route", "--floorplan", path, "--agents", str(tmp_path / "agents.csv"), "--json"]
    assert main(route) == 2
    assert "routes would run outside the building" in capsys.readouterr().err
    assert main(route + ["--allow-leaks"]) == 0
    with pytest.raises(FloorplanLeakError):
        EvacService(ServerConfig(floorplan=path))
    assert EvacService(ServerConfig(floorplan=path, allow_leaks=True)).plan.name == "m"


def test_the_authors_raw_map_leaks_and_its_unknown_reads_as_free(real_map, capsys):
    assert main(["floorplan", "check", "--floorplan", str(real_map), "--json"]) == 1
    found = {p["kind"] for p in json.loads(capsys.readouterr().out)["problems"]}
    assert {"leak", "unknown_as_free", "no_exits"} <= found


def test_bundled_floorplans_pass(small_plan, school_plan):
    for plan in (small_plan, school_plan):
        assert not any(p.blocking for p in check.check(plan)), plan.name
