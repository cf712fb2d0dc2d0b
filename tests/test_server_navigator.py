"""Routes as the server reads them off the field: ETA, memoized corners, new field versions, snapping, instructions."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from evac.density import people_per_m2
from evac.density.sightline import line_is_clear
from evac.routing.simplify import simplify_cells
from evac.routing.eta import walk_eta_s
from evac.server.errors import OutOfMap
from evac.server.instructions import route_instructions
from evac.server.navigator import Navigator
from evac.server.routetable import UNKNOWN, first_corner, step_times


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


def fresh_route(navigator: Navigator, node: int) -> tuple[list[list[float]], float]:
    """Waypoints and ETA of a node's route computed from scratch: follow the field, simplify the walk."""
    walk, length = navigator.field.follow(np.array([node]))
    walk = walk[0, : length[0]]
    crowd = people_per_m2(navigator.grid[tuple(navigator.graph.cell_rc.T)], gamma=navigator.gamma)
    eta = step_times(navigator.graph, navigator.field, crowd)[walk].sum()
    corners = simplify_cells(navigator.plan.free, navigator.graph.cell_rc[walk])
    return np.round(navigator.plan.cell_to_world(corners[:, 0], corners[:, 1]), 3).tolist(), eta


def test_memoized_routes_equal_simplified_walks(navigator):
    nodes = np.flatnonzero(navigator.field.exit_index >= 0)
    for node in [*nodes[::53], *nodes[::53][::-1]]:  # the second pass reads the memo filled by the first
        plan = navigator.routes.plan(int(node))
        waypoints, eta = fresh_route(navigator, int(node))
        assert plan.waypoints == waypoints
        assert plan.eta_s == pytest.approx(eta, rel=1e-9)
        assert plan.exit_index == navigator.field.exit_index[node]
        assert legs_are_clear(navigator, plan.waypoints)


def test_a_new_field_version_gives_the_new_route(small_plan):
    navigator = Navigator(small_plan)
    start = np.array([4.0, 7.0])
    before = navigator.route(start)
    ahead = np.array(before.waypoints[1])  # crowd the first leg: the field must send the person elsewhere
    for i, t in enumerate(np.linspace(0.1, 0.9, 40)):
        navigator.report(f"p{i}", start + t * (ahead - start))
    asyncio.run(navigator.tick())
    after = navigator.route(start)
    node = navigator.node_at(start)
    waypoints, eta = fresh_route(navigator, node)
    assert after.waypoints == waypoints and after.eta_s == pytest.approx(eta, rel=1e-9)
    assert after.waypoints != before.waypoints and after.eta_s > before.eta_s


def test_corners_kept_from_earlier_fields_are_those_of_the_new_field(small_plan):
    navigator = Navigator(small_plan)
    rng = np.random.default_rng(3)
    nodes = np.flatnonzero(navigator.field.exit_index >= 0)
    crowd = navigator.graph.node_xy(rng.choice(nodes, 60))
    for step in range(6):  # the crowd drifts; each tick keeps the corners whose walks did not change
        for node in rng.choice(nodes, 40):
            navigator.routes.plan(int(node))
        crowd += rng.normal(0.0, 0.3, crowd.shape)
        for i, xy in enumerate(crowd):
            navigator.report(f"p{i}", xy)
        asyncio.run(navigator.tick())
    table = navigator.routes
    known = np.flatnonzero(table._corner != UNKNOWN)
    assert len(known) > 100
    fresh = [first_corner(table._free, table._cell_rc, table._next, int(n)) for n in known]
    np.testing.assert_array_equal(table._corner[known], fresh)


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
