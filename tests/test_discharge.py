"""Exit capacities measured between re-plans (``evac.routing.discharge``), against counted truth."""

from __future__ import annotations

import numpy as np

from evac.floorplan.model import Floorplan, Region
from evac.routing.grid import build_graph
from evac.routing.network import build_network
from evac.routing.policy import LiveState, make_policy
from evac.routing.discharge import LEAST_SHARE, SMOOTHING, DischargeMeter


def test_an_exit_that_kept_a_queue_is_measured_at_the_rate_people_left():
    meter = DischargeMeter(exits=2, speed_mps=1.0)
    meter.observe(0.0, None)
    meter.record(0.0, np.array([0] * 10 + [1] * 3), np.array([1.0] * 10 + [20.0] * 3))
    meter.observe(5.0, np.array([0] * 4 + [1] * 3))  # 6 of the 10 within 5 m of exit 0 left
    assert meter.capacity_ps[0] == 6 / 5.0
    assert np.isnan(meter.capacity_ps[1])  # nobody was near exit 1
    assert np.allclose(meter.capacities(np.array([2.6, 2.6])), [1.2, 2.6])


def test_an_exit_that_passed_everyone_near_it_is_at_least_that_fast():
    meter = DischargeMeter(exits=1, speed_mps=1.0)
    meter.observe(0.0, None)
    meter.record(0.0, np.zeros(8, dtype=int), np.array([1.0] * 8))
    meter.observe(2.0, np.zeros(0, dtype=int))  # all 8 left in 2 s: no queue remained
    assert np.isnan(meter.capacity_ps[0]) and meter.at_least_ps[0] == 4.0
    assert meter.capacities(np.array([2.6]))[0] == 4.0
    assert meter.capacities(np.array([5.0]))[0] == 5.0


def test_measurements_are_smoothed_and_a_new_evacuation_forgets_them():
    meter = DischargeMeter(exits=1, speed_mps=1.0)
    meter.observe(0.0, None)
    meter.record(0.0, np.zeros(20, dtype=int), np.zeros(20))
    meter.observe(5.0, np.zeros(10, dtype=int))  # 10 left: 2 /s
    meter.record(5.0, np.zeros(10, dtype=int), np.zeros(10))
    meter.observe(10.0, np.zeros(5, dtype=int))  # 5 left of 10 waiting: 1 /s
    assert np.isclose(meter.capacity_ps[0], (1 - SMOOTHING) * 2.0 + SMOOTHING * 1.0)
    meter.observe(0.0, None)
    assert np.isnan(meter.capacity_ps[0]) and meter.at_least_ps[0] == 0.0


def test_an_exit_that_passed_nobody_is_planned_slow_not_closed():
    meter = DischargeMeter(exits=1, speed_mps=1.0)
    meter.observe(0.0, None)
    meter.record(0.0, np.zeros(5, dtype=int), np.zeros(5))
    meter.observe(5.0, np.zeros(5, dtype=int))  # a jam: nobody left
    assert meter.capacity_ps[0] == 0.0
    assert meter.capacities(np.array([2.6]))[0] == LEAST_SHARE * 2.6


def corridor_plan() -> Floorplan:
    """A 40 m x 4 m corridor (walls round it) with a 3 m exit at each end (W at x = 0, E at x = 40)."""
    res = 0.5
    free = np.ones((int(5 / res), int(40 / res)), dtype=bool)
    free[0, :] = free[-1, :] = False
    exits = [Region("W", np.array([[0, 1], [res, 1], [res, 4], [0, 4]])),
             Region("E", np.array([[40 - res, 1], [40, 1], [40, 4], [40 - res, 4]]))]
    return Floorplan(free=free, resolution=res, exits=exits, name="corridor")


def test_the_plan_moves_people_off_an_exit_that_passes_fewer_than_the_model_says():
    graph = build_graph(corridor_plan())
    net = build_network(graph.plan)
    crowd = np.column_stack([np.linspace(1.0, 14.0, 120), np.tile([1.5, 2.5, 3.5], 40)])
    metered = make_policy("reserve", graph, network=net)
    first = metered.plan(LiveState(xy=crowd, time_s=0.0))
    heading_w = crowd[first.exits == 0]
    # 5 s later nobody has left by W (a jam); everyone is where they were
    again = metered.plan(LiveState(xy=crowd, current=first.exits, time_s=5.0))
    fresh = make_policy("reserve", graph, network=net).plan(LiveState(xy=crowd, time_s=0.0))
    assert len(heading_w) > 60
    assert metered.meter.capacity_ps[0] == 0.0 and np.isnan(metered.meter.capacity_ps[1])
    assert (again.exits == 1).sum() > (fresh.exits == 1).sum() + 10
