"""Routes as the server reads them off the field: ETA, reuse of the previous route, snapping, instructions."""

from __future__ import annotations

import numpy as np
import pytest

from density.sightline import line_is_clear
from routing.eta import walk_eta_s
from server.errors import OutOfMap
from server.instructions import route_instructions
from server.navigator import Navigator, step_times


@pytest.fixture(scope="module")
def navigator(small_plan):
    return Navigator(small_plan)


def legs_are_clear(navigator: Navigator, waypoints: list[list[float]]) -> bool:
    cells = [navigator.plan.world_to_cell(np.array(p)) for p in waypoints]
    return all(line_is_clear(navigator.plan.free, int(a[0]), int(a[1]), int(b[0]), int(b[1]))
               for a, b in zip(cells[:-1], cells[1:]))


def test_move_times_sum_to_the_routing_eta(navigator):
    rng = np.random.default_rng(1)
    crowd = rng.uniform(0, 3, navigator.graph.nodes)
    times = step_times(navigator.graph, navigator.field, crowd)
    nodes = np.flatnonzero(navigator.field.exit_index >= 0)[::97]
    walk, length = navigator.field.follow(nodes)
    expected = walk_eta_s(navigator.graph, walk, length, crowd)
    got = [times[walk[i, : length[i]]].sum() for i in range(len(nodes))]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_walking_along_a_route_reuses_it_and_matches_a_fresh_route(navigator, monkeypatch):
    import server.navigator

    simplified = []
    original = server.navigator.simplify_cells
    monkeypatch.setattr(server.navigator, "simplify_cells", lambda *a: simplified.append(1) or original(*a))
    start = navigator.graph.node_xy(np.flatnonzero(navigator.field.exit_index >= 0)[1500])
    plan = navigator.route(start)
    walk_xy = navigator.graph.node_xy(plan.walk)
    steps = walk_xy[1:-1:3]
    for xy in steps:
        plan = navigator.route(xy, previous=plan)
        fresh = navigator.route(xy)
        assert plan.exit_index == fresh.exit_index
        assert plan.waypoints[-1] == fresh.waypoints[-1]
        assert plan.eta_s == pytest.approx(fresh.eta_s)
        assert legs_are_clear(navigator, plan.waypoints)
        assert (plan.walk == fresh.walk).all()
    assert len(steps) >= 5 and len(simplified) <= 1 + len(steps) + len(steps) // 2  # most steps reused it


def test_positions_in_walls_snap_to_the_floor_or_are_refused(navigator, small_plan):
    wall = np.argwhere(~small_plan.free)
    near = next(rc for rc in wall if small_plan.free[max(rc[0] - 1, 0):rc[0] + 2, max(rc[1] - 1, 0):rc[1] + 2].any())
    xy = small_plan.cell_to_world(*near)
    assert navigator.route(xy).exit_name in small_plan.exit_names()
    with pytest.raises(OutOfMap, match="outside"):
        navigator.route(np.array([-10.0, 3.0]))


def test_instructions_turn_relative_to_the_heading():
    waypoints = [[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]
    assert route_instructions(waypoints, heading_deg=0.0, exit_name="A") == [
        "Go straight and walk 10 m", "Turn left and walk 5 m", "Leave through exit A"]
    assert route_instructions(waypoints, heading_deg=180.0, exit_name="A")[0] == "Turn around and walk 10 m"
    assert route_instructions(waypoints, heading_deg=None, exit_name="A")[0] == "Walk 10 m towards east"
    assert route_instructions([[1.0, 1.0]], heading_deg=None, exit_name="B") == ["You are at exit B"]
