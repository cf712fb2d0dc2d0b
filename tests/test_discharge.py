"""Exit capacities measured between re-plans (``evac.routing.discharge``), against counted truth."""

from __future__ import annotations

import numpy as np

from evac.floorplan.model import Floorplan, Region
from evac.routing.grid import build_graph
from evac.routing.network import build_network
from evac.routing.policy import LiveState, make_policy
from evac.routing.discharge import LEAST_SHARE, SMOOTHING, DischargeMeter


def flowing_meter(exits: int, heading: np.ndarray, walk_m: np.ndarray, left: int) -> DischargeMeter:
    """A meter whose first interval (0-5 s) saw ``left`` of the people heading to exit 0 leave (flow established,
    nothing measured yet), recorded again at 5 s with everyone still there."""
    meter = DischargeMeter(exits=exits, speed_mps=1.0)
    meter.observe(0.0, None)
    meter.record(0.0, np.concatenate([[0] * left, heading]), np.concatenate([[0.0] * left, walk_m]))
    meter.observe(5.0, heading)
    meter.record(5.0, heading, walk_m)
    return meter


def test_an_exit_that_kept_a_queue_is_measured_at_the_rate_people_left():
    meter = flowing_meter(2, np.array([0] * 10 + [1] * 3), np.array([1.0] * 10 + [20.0] * 3), left=2)
    assert np.isnan(meter.capacity_ps).all()  # the first interval of flow measures nothing
    meter.observe(10.0, np.array([0] * 4 + [1] * 3))  # 6 of the 10 within 5 m of exit 0 left
    assert meter.capacity_ps[0] == 6 / 5.0
    assert np.isnan(meter.capacity_ps[1])  # nobody was near exit 1
    assert np.allclose(meter.capacities(np.array([2.6, 2.6])), [1.2, 2.6])


def test_a_crowd_that_is_not_walking_yet_measures_nothing():
    meter = DischargeMeter(exits=1, speed_mps=1.0)
    meter.observe(0.0, None)
    for t in (0.0, 5.0, 10.0):  # everyone stands within a free walk of the exit, nobody leaves
        meter.observe(t, np.zeros(8, dtype=int))
        meter.record(t, np.zeros(8, dtype=int), np.ones(8))
    assert np.isnan(meter.capacity_ps[0]) and meter.capacities(np.array([2.6]))[0] == 2.6


def test_an_exit_that_passed_everyone_near_it_is_at_least_that_fast():
    meter = flowing_meter(1, np.zeros(8, dtype=int), np.ones(8), left=1)
    meter.observe(7.0, np.zeros(0, dtype=int))  # all 8 left in 2 s: no queue remained
    assert np.isnan(meter.capacity_ps[0]) and meter.at_least_ps[0] == 4.0
    assert meter.capacities(np.array([2.6]))[0] == 4.0
    assert meter.capacities(np.array([5.0]))[0] == 5.0


def test_measurements_are_smoothed_and_a_new_evacuation_forgets_them():
    meter = flowing_meter(1, np.zeros(20, dtype=int), np.zeros(20), left=3)
    meter.observe(10.0, np.zeros(10, dtype=int))  # 10 left: 2 /s
    meter.record(10.0, np.zeros(10, dtype=int), np.zeros(10))
    meter.observe(15.0, np.zeros(5, dtype=int))  # 5 left of 10 waiting: 1 /s
    assert np.isclose(meter.capacity_ps[0], (1 - SMOOTHING) * 2.0 + SMOOTHING * 1.0)
    meter.observe(0.0, None)
    assert np.isnan(meter.capacity_ps[0]) and meter.at_least_ps[0] == 0.0


def test_an_exit_that_nearly_stopped_is_planned_slow_not_closed():
    meter = flowing_meter(1, np.zeros(5, dtype=int), np.zeros(5), left=2)
    meter.observe(10.0, np.zeros(4, dtype=int))  # a jam: one person in 5 s
    assert meter.capacity_ps[0] == 0.2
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
    west = np.flatnonzero(first.exits == 0)
    # by 5 s two people have left by W (its flow is established); by 10 s one more, the rest stand where they were
    stay = np.setdiff1d(np.arange(len(crowd)), west[:2])
    second = metered.plan(LiveState(xy=crowd[stay], current=first.exits[stay], time_s=5.0))
    stay2 = np.setdiff1d(np.arange(len(stay)), np.flatnonzero(second.exits == 0)[:1])
    again = metered.plan(LiveState(xy=crowd[stay][stay2], current=second.exits[stay2], time_s=10.0))
    fresh = make_policy("reserve", graph, network=net).plan(LiveState(xy=crowd[stay][stay2], time_s=0.0))
    assert len(west) > 60
    assert metered.meter.capacity_ps[0] == 0.2 and np.isnan(metered.meter.capacity_ps[1])
    assert (again.exits == 1).sum() > (fresh.exits == 1).sum() + 10
