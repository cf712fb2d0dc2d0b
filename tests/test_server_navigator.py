"""Routes as the server reads them off the policy's fields: ETA, memoized corners, assignments, new field versions,
hazards, snapping, instructions."""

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


def field_of(navigator: Navigator, exit_index: int = 0):
    """One exit's field as the navigator's route table reads it."""
    return navigator.tables[exit_index].field


def legs_are_clear(navigator: Navigator, waypoints: list[list[float]]) -> bool:
    cells = [navigator.plan.world_to_cell(np.array(p)) for p in waypoints]
    return all(line_is_clear(navigator.plan.free, int(a[0]), int(a[1]), int(b[0]), int(b[1]))
               for a, b in zip(cells[:-1], cells[1:]))


def test_move_times_sum_to_the_routing_eta(navigator):
    rng = np.random.default_rng(1)
    crowd = rng.uniform(0, 3, navigator.graph.nodes)
    field = field_of(navigator)
    times = step_times(navigator.graph, field, crowd)
    nodes = np.flatnonzero(field.exit_index >= 0)[::97]
    walk, length = field.follow(nodes)
    expected = walk_eta_s(navigator.graph, walk, length, crowd)
    got = [times[walk[i, : length[i]]].sum() for i in range(len(nodes))]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def fresh_route(navigator: Navigator, node: int, exit_index: int) -> tuple[list[list[float]], float]:
    """Waypoints and ETA of a node's route to an exit computed from scratch: follow the field, simplify the walk."""
    field = field_of(navigator, exit_index)
    walk, length = field.follow(np.array([node]))
    walk = walk[0, : length[0]]
    crowd = people_per_m2(navigator.grid[tuple(navigator.graph.cell_rc.T)], gamma=navigator.gamma)
    eta = step_times(navigator.graph, field, crowd)[walk].sum()
    corners = simplify_cells(navigator.plan.free, navigator.graph.cell_rc[walk])
    return np.round(navigator.plan.cell_to_world(corners[:, 0], corners[:, 1]), 3).tolist(), eta


@pytest.mark.parametrize("exit_index", [0, 1])
def test_memoized_routes_equal_simplified_walks(navigator, exit_index):
    nodes = np.flatnonzero(field_of(navigator, exit_index).exit_index >= 0)
    for node in [*nodes[::53], *nodes[::53][::-1]]:  # the second pass reads the memo filled by the first
        plan = navigator.tables[exit_index].plan(int(node))
        waypoints, eta = fresh_route(navigator, int(node), exit_index)
        assert plan.waypoints == waypoints
        assert plan.eta_s == pytest.approx(eta, rel=1e-9)
        assert plan.exit_index == exit_index
        assert legs_are_clear(navigator, plan.waypoints)


def test_a_new_paper_field_gives_the_new_route(small_plan):
    navigator = Navigator(small_plan, policy="paper")
    start = np.array([4.0, 7.0])
    before = navigator.route(start)
    ahead = np.array(before.waypoints[1])  # crowd the first leg: the field must send the person elsewhere
    crowd = {f"p{i}": start + t * (ahead - start) for i, t in enumerate(np.linspace(0.1, 0.9, 40))}
    for client_id, xy in crowd.items():
        navigator.report(client_id, xy)
    asyncio.run(navigator.tick())
    asyncio.run(navigator.replan(crowd))
    after = navigator.route(start)
    waypoints, eta = fresh_route(navigator, navigator.node_at(start), after.exit_index)
    assert after.waypoints == waypoints and after.eta_s == pytest.approx(eta, rel=1e-9)
    assert after.waypoints != before.waypoints


def test_clients_keep_their_assigned_exit_until_the_policy_moves_them(small_plan):
    navigator = Navigator(small_plan, policy="nearest")
    start = np.array([4.0, 7.0])
    first = navigator.route(start, "me")
    other = next(k for k in range(len(small_plan.exits)) if k != first.exit_index)
    navigator.assigned["me"] = other  # as a re-plan would
    navigator.planned.add("me")
    assert navigator.route(start, "me").exit_index == other
    assert navigator.route(start).exit_index == first.exit_index  # no client: the cheapest exit
    asyncio.run(navigator.replan({"me": start}))  # nearest keeps an exit that stays open
    assert navigator.route(start, "me").exit_index == other


def test_newcomers_are_placed_by_the_policy_and_nobody_else_moves(small_plan):
    navigator = Navigator(small_plan, policy="best")
    rng = np.random.default_rng(5)
    nodes = np.flatnonzero(np.isfinite(navigator.fields.cost).all(axis=0))
    crowd = {f"p{i}": xy for i, xy in enumerate(navigator.graph.node_xy(rng.choice(nodes, 40)))}
    asyncio.run(navigator.replan(crowd))
    assert navigator.planned == set(crowd)
    other = next(k for k in range(len(small_plan.exits)) if k != navigator.assigned["p0"])
    navigator.assigned["p0"] = other  # no plan gave this: only the next re-plan may change it
    start = np.array([4.0, 7.0])
    navigator.route(start, "new")  # its first route, before any plan saw it: the nearest exit
    assert "new" not in navigator.planned
    meter = navigator.policy.meter._last
    assert asyncio.run(navigator.place_newcomers({**crowd, "new": start})) == 1
    assert navigator.planned == {*crowd, "new"} and navigator.assigned["p0"] == other
    assert navigator.policy.meter._last is meter  # the exit meter measures re-plans only
    assert asyncio.run(navigator.place_newcomers({**crowd, "new": start, "far": np.array([-50.0, -50.0])})) == 0
    assert (navigator.replans, navigator.newcomer_plans) == (1, 1)
    asyncio.run(navigator.replan({**crowd, "new": start}))
    assert navigator.policy.meter._last is not meter


def test_a_closed_exit_moves_its_clients_at_the_next_replan(small_plan):
    navigator = Navigator(small_plan)
    start = np.array([4.0, 7.0])
    exit_index = navigator.route(start, "me").exit_index
    navigator.hazards.add(exit=small_plan.exit_names()[exit_index])
    asyncio.run(navigator.replan({"me": start}))
    after = navigator.route(start, "me")
    assert after.exit_index != exit_index and np.isfinite(after.eta_s)


def test_corners_kept_from_earlier_fields_are_those_of_the_new_field(small_plan):
    navigator = Navigator(small_plan, policy="paper")
    rng = np.random.default_rng(3)
    nodes = np.flatnonzero(field_of(navigator).exit_index >= 0)
    crowd = navigator.graph.node_xy(rng.choice(nodes, 60))
    for step in range(6):  # the crowd drifts; each re-plan keeps the corners whose walks did not change
        for node in rng.choice(nodes, 40):
            navigator.tables[0].plan(int(node))
        crowd += rng.normal(0.0, 0.3, crowd.shape)
        for i, xy in enumerate(crowd):
            navigator.report(f"p{i}", xy)
        asyncio.run(navigator.tick())
        asyncio.run(navigator.replan({f"p{i}": xy for i, xy in enumerate(crowd)}))
    table = navigator.tables[0]
    known = np.flatnonzero(table._corner != UNKNOWN)
    assert len(known) > 100
    fresh = [first_corner(table._free, table._clear, table._cell_rc, table._next, int(n)) for n in known]
    np.testing.assert_array_equal(table._corner[known], fresh)


def test_a_tick_keeps_every_route_worked_out_when_no_walk_changed(small_plan):
    navigator = Navigator(small_plan)
    start = np.array([4.0, 7.0])
    before = navigator.route(start, "me")
    table = navigator.tables[before.exit_index]
    navigator.report("me", start)
    asyncio.run(navigator.tick())
    after = navigator.tables[before.exit_index]
    assert after is not table and after._corner is table._corner  # the memo is shared, not copied
    assert navigator.route(start, "me").waypoints == before.waypoints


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
