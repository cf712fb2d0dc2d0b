"""The people-sized grid: coarse cells keep the fine grid's walls and openings, routes match the fine grid's."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from conftest import SHARED
from evac.cli import main as cli_main
from evac.floorplan.model import Floorplan, Region
from evac.routing.bench import random_agents
from evac.routing.field import compute_field
from evac.routing.grid import build_graph
from evac.routing.planners import Planner
from evac.routing.resolution import factor_for, people_grid
from evac.routing.route import route_crowd
from evac.server.navigator import Navigator

REAL_MAP = SHARED / "real" / "bh_9f_real" / "bh_9f_real.pgm"
REAL_EXITS = {"north": [-5.0, 11.3, -3.4, 11.9], "west": [-13.0, 9.5, -12.6, 11.0]}
"""Exits of the authors' map, added by hand (the map has none)."""


def upsampled(plan: Floorplan, factor: int) -> Floorplan:
    """The same floor with each cell split into factor x factor cells."""
    free = np.repeat(np.repeat(plan.free, factor, axis=0), factor, axis=1)
    return Floorplan(free=free, resolution=plan.resolution / factor, origin=plan.origin, exits=plan.exits,
                     name=f"{plan.name}-fine")


def two_rooms(*, door: bool) -> Floorplan:
    """A 6 m x 3 m floor at 0.05 m split by a one-cell wall at x = 3.025 m, off the 0.5 m block edges;
    one exit in the west room; optionally a one-cell gap (0.05 m) in the wall."""
    free = np.ones((60, 120), dtype=bool)
    free[[0, -1], :] = free[:, [0, -1]] = False
    free[:, 60] = False  # x in [3.0, 3.05): inside the block [3.0, 3.5)
    if door:
        free[33, 60] = True
    exit_rect = np.array([[0.0, 1.0], [0.05, 1.0], [0.05, 2.0], [0.0, 2.0]])
    free[20:40, 0] = True
    return Floorplan(free=free, resolution=0.05, exits=[Region(name="W", polygon=exit_rect)])


def segments_clear(plan: Floorplan, path: np.ndarray) -> bool:
    """Every leg of a world path, sampled every 1 cm, lies on free fine cells."""
    for a, b in zip(path[:-1], path[1:]):
        t = np.linspace(0.0, 1.0, int(np.hypot(*(b - a)) / 0.01) + 2)[:, None]
        if not plan.is_free(a + t * (b - a)).all():
            return False
    return True


def polyline_m(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def test_factor_keeps_coarse_maps_and_coarsens_fine_ones():
    assert [factor_for(r) for r in (1.0, 0.5, 0.3125, 0.25, 0.2, 0.1, 0.05)] == [1, 1, 1, 1, 2, 5, 10]


def test_a_thin_wall_stays_closed_and_a_one_cell_gap_stays_open():
    closed = people_grid(two_rooms(door=False))
    east = np.array([[4.5, 1.5]])
    assert closed.factor == 10 and closed.plan.free.all()  # every block has free cells, the wall is in the moves
    assert not np.isfinite(compute_field(closed.graph, None).cost[closed.graph.node_at(east)]).any()
    opened = people_grid(two_rooms(door=True))
    field = compute_field(opened.graph, None, beta=1.0)
    assert np.isfinite(field.cost[opened.graph.node_at(east)]).all()
    crowd = route_crowd(Planner(opened.graph), east, use_density=False, people=opened)
    path = crowd.routes[0].path
    assert segments_clear(opened.fine, path)
    gap = opened.fine.cell_to_world(np.array(33), np.array(60))
    assert np.min(np.linalg.norm(path - gap, axis=1)) < 0.1  # the route goes through the gap


def test_exits_stay_reachable_from_every_cell_that_reaches_one(small_plan):
    fine = upsampled(small_plan, 5)  # 0.05 m cells, walls of 5 cells inside 10-cell blocks
    people = people_grid(fine)
    fine_graph = build_graph(fine)
    reach = np.isfinite(compute_field(fine_graph, None).cost)
    rc = fine_graph.cell_rc[reach]
    coarse_nodes = people.node_of_fine(rc[:, 0], rc[:, 1])
    assert (coarse_nodes >= 0).all()
    assert np.isfinite(compute_field(people.graph, None).cost[coarse_nodes]).all()


def test_routes_on_the_people_grid_match_the_fine_grid(small_plan):
    """Exactness kept: path lengths within one coarse cell of the fine grid's, no leg through a fine wall."""
    fine = upsampled(small_plan, 5)
    people = people_grid(fine)
    coarse_cell = people.plan.resolution
    xy = random_agents(fine, 150, seed=3)
    coarse = route_crowd(Planner(people.graph), xy, use_density=False, beta=1.0, people=people)
    exact = route_crowd(Planner(build_graph(fine)), xy, use_density=False, beta=1.0)
    assert len(coarse.routes) == len(exact.routes) == len(xy)
    exits = fine.exit_mask()
    for a, b in zip(coarse.routes, exact.routes):
        np.testing.assert_allclose(a.path[0], b.path[0])
        assert abs(polyline_m(a.path) - polyline_m(b.path)) <= coarse_cell
        assert segments_clear(fine, a.path)
        row, col = fine.world_to_cell(a.path[-1])
        assert exits[row, col] >= 0


def test_a_person_inside_a_fine_wall_gets_an_error(small_plan):
    fine = upsampled(small_plan, 5)
    people = people_grid(fine)
    wall = fine.cell_to_world(*np.argwhere(~fine.free)[len(np.argwhere(~fine.free)) // 2])
    crowd = route_crowd(Planner(people.graph), np.array([wall, [12.0, 7.0]]), people=people)
    assert "inside a wall" in crowd.outcomes[0]
    assert not isinstance(crowd.outcomes[1], str)


def test_the_navigator_plans_on_the_people_grid_and_answers_on_the_fine_grid(small_plan):
    fine = upsampled(small_plan, 5)
    navigator = Navigator(fine)
    assert navigator.grid.shape == navigator.density.plan.shape == (28, 48)
    plan = navigator.route(np.array([3.0, 2.0]))
    assert plan.exit_name in ("W", "E")
    exits = fine.exit_mask()
    for tick in range(3):  # a crowd in the corridor changes the ETAs; legs carried over must stay right
        for routes in navigator.tables:  # the route table of every exit
            nodes = np.flatnonzero(routes.field.exit_index >= 0)
            routes.warm(nodes[tick::5])
            for node in nodes[::3]:  # warmed and cold routes alike: every leg clear on the fine grid
                waypoints = np.array(routes.plan(int(node)).waypoints)
                assert segments_clear(fine, waypoints)
                row, col = fine.world_to_cell(waypoints[-1])
                assert exits[row, col] >= 0
        crowd = {f"p{i}": np.array([x, 7.0 + 0.5 * tick]) for i, x in enumerate(np.linspace(2.0, 22.0, 40 * (tick + 1)))}
        for client_id, xy in crowd.items():
            navigator.report(client_id, xy)
        asyncio.run(navigator.tick())
        asyncio.run(navigator.replan(crowd))


@pytest.fixture()
def real_floorplan(tmp_path):
    """The authors' ROS map (../shared) with the two exits added by hand, as a floorplan YAML in tmp_path."""
    if not REAL_MAP.is_file():
        pytest.skip("../shared/real/bh_9f_real is not present")
    exits = "\n".join(f"- {{name: {name}, rect: {rect}}}" for name, rect in REAL_EXITS.items())
    yaml_path = tmp_path / "bh_9f.yaml"
    yaml_path.write_text(f"image: {REAL_MAP}\nresolution: 0.05\norigin: [-13.8, -4.1, 0.0]\nnegate: 0\n"
                         f"occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\nexits:\n{exits}\n")
    return yaml_path


def test_evac_route_on_the_authors_map(real_floorplan, tmp_path, capsys):
    from evac.floorplan.io import load

    plan = load(real_floorplan)
    agents = tmp_path / "agents.csv"
    np.savetxt(agents, random_agents(plan, 300, seed=1), delimiter=",", header="x,y", comments="")
    out = tmp_path / "routes.json"
    route = ["route", "--floorplan", str(real_floorplan), "--agents", str(agents), "--out", str(out)]
    assert cli_main(route) == 2 and "leaks" in capsys.readouterr().err  # the raw map's unknown grey reads as free
    assert cli_main(route + ["--allow-leaks"]) == 0  # routing the fine raw grid is what this measures
    routes = json.loads(out.read_text())["routes"]
    assert len(routes) == 300 and all("exit" in r for r in routes)
    assert {r["exit"] for r in routes} == set(REAL_EXITS)
    for r in routes:
        assert segments_clear(plan, np.array(r["path"]))


@pytest.mark.slow
def test_bench_routing_measures_growth(tmp_path, capsys):
    report = tmp_path / "growth.json"
    assert cli_main(["bench", "routing", "--resolutions", "1,0.2", "--agents", "10,100", "--repeats", "2",
                     "--report", str(report), "--plot", str(tmp_path / "growth.png")]) == 0
    results = json.loads(report.read_text())["results"]
    assert [(r["cells"], r["people_cells"], r["agents"]) for r in results] == [
        (10_000, 10_000, 10), (10_000, 10_000, 100), (250_000, 62_500, 10), (250_000, 62_500, 100)]
    assert all(r["update_s"] > 0 and r["peak_rss_mb"] > 0 and r["startup_s"] > 0 for r in results)
    assert (tmp_path / "growth.png").stat().st_size > 0
    assert "| 250,000 | 0.2 | 62,500 |" in capsys.readouterr().out


def test_coarse_values_on_the_fine_grid_take_their_block(small_plan):
    people = people_grid(upsampled(small_plan, 5))
    coarse = np.arange(people.plan.free.size, dtype=float).reshape(people.plan.shape)
    fine = people.to_fine(coarse)
    assert fine.shape == people.fine.shape
    rc = np.argwhere(people.fine.free)[::997]
    block = people.graph.cell_rc[people.node_of_fine(rc[:, 0], rc[:, 1])]
    np.testing.assert_array_equal(fine[rc[:, 0], rc[:, 1]], coarse[block[:, 0], block[:, 1]])
