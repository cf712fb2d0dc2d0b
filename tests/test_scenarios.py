"""Scenarios: crowd placement, blocked exits learnt by sight or known from the start, scenario files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evac.cli import main
from evac.floorplan.bundled import path as bundled_path
from evac.routing.grid import build_graph
from evac.routing.policy import make_policy
from evac.sim.crowd import CrowdConfig, CrowdSim
from evac.sim.advising import SIGHT_M
from evac.sim.scenario import ASSEMBLY_SHARE, ScenarioError, busiest_exit, largest_rooms, load_scenario


def test_assembly_puts_its_share_in_the_largest_rooms(school_plan):
    starts = load_scenario("assembly").starts(school_plan, 300, np.random.default_rng(0))
    mask = largest_rooms(school_plan)
    row, col = school_plan.world_to_cell(starts)
    assert (mask[row, col]).sum() >= round(ASSEMBLY_SHARE * 300)
    assert len(np.unique(np.round(starts, 3), axis=0)) == 300


def test_a_scenario_file_places_shares_and_schedules_hazards(tmp_path, small_plan):
    path = tmp_path / "fire.yaml"
    path.write_text("crowd:\n  - {rect: [1, 1, 6, 13], share: 0.5}\nhazards:\n  - {exit: W, start_s: 20}\n")
    scenario = load_scenario(str(path))
    starts = scenario.starts(small_plan, 40, np.random.default_rng(1))
    assert ((starts[:, 0] <= 6.1) & (starts[:, 0] >= 0.9)).sum() >= 20
    book = scenario.hazard_book(build_graph(small_plan), starts)
    assert book.closure(10.0).closed_exits.tolist() == [False, False]
    assert book.closure(20.0).closed_exits.tolist() == [True, False]
    path.write_text("hazards:\n  - {exit: W}\n  - {exit: E}\n")
    with pytest.raises(ScenarioError, match="no exit would remain"):
        load_scenario(str(path)).hazard_book(build_graph(small_plan), starts)


def run_blocked(plan, name, *, scenario="blocked-exit"):
    graph = build_graph(plan)
    starts = load_scenario("uniform").starts(plan, 40, np.random.default_rng(2))
    closed = busiest_exit(graph, starts)
    book = load_scenario(scenario).hazard_book(graph, starts)
    seen = []
    record = CrowdSim(graph, CrowdConfig(max_time_s=300)).run(
        starts, make_policy(name, graph), hazards=book, observer=lambda t, xy, active: seen.append(xy.copy()))
    return graph, plan.exit_names().index(closed), record, seen


@pytest.mark.parametrize("name", ["nearest", "nearest-informed", "best"])
def test_nobody_leaves_by_the_blocked_exit_and_everyone_gets_out(small_plan, name):
    graph, closed, record, _ = run_blocked(small_plan, name)
    assert np.isfinite(record.exit_time_s).all() and (record.exit_used != closed).all()


def test_uninformed_people_turn_only_within_sight_of_the_closed_exit(small_plan):
    graph, closed, record, seen = run_blocked(small_plan, "nearest")
    informed = run_blocked(small_plan, "nearest-informed")[2]
    assert record.switches > 0 and informed.switches == 0  # the informed never head there
    distance = make_policy("nearest", graph).distance(None).cost[closed]
    closest = np.min([distance[graph.node_at(xy)] for xy in seen], axis=0)
    turned = record.exit_used != make_policy("nearest", graph).distance(None).best_exit(graph.node_at(seen[0]))
    assert (closest[turned] <= SIGHT_M + 0.5).all()  # they came within sight before turning
    assert record.egress_s > informed.egress_s


def test_a_fire_later_moves_the_informed_at_once(small_plan, tmp_path):
    graph = build_graph(small_plan)
    starts = load_scenario("uniform").starts(small_plan, 40, np.random.default_rng(2))
    closed = busiest_exit(graph, starts)
    path = tmp_path / "fire.yaml"
    path.write_text(f"hazards:\n  - {{exit: {closed}, start_s: 3}}\n")
    book = load_scenario(str(path)).hazard_book(graph, starts)
    record = CrowdSim(graph, CrowdConfig(max_time_s=300)).run(starts, make_policy("nearest-informed", graph),
                                                              hazards=book)
    by_closed = record.exit_used == small_plan.exit_names().index(closed)
    assert record.switches > 0 and np.isfinite(record.exit_time_s).all()
    assert (record.exit_time_s[by_closed] <= 3.0 + 1e-9).all()  # nobody leaves by it once it is closed


def test_sweep_records_carry_the_scenario(tmp_path, capsys):
    floor = str(bundled_path("small"))
    assert main(["simulate", "--floorplan", floor, "--scenario", "blocked-exit", "--strategy",
                 "nearest,nearest-informed", "--sweep", "0.1", "--trials", "1", "--out", str(tmp_path),
                 "--json", "--quiet"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["scenario"] for r in records] == ["blocked-exit", "blocked-exit"]
    assert all(r["ratio_to_bound"] >= 1.0 for r in records)  # no run beats the lower bound
    assert json.loads((tmp_path / "sweep.json").read_text())[0]["scenario"] == "blocked-exit"
