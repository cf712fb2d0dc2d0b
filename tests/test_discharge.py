"""Exit capacities measured between re-plans (``evac.routing.discharge``), against counted truth."""

from __future__ import annotations

import numpy as np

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
