"""Each exit's discharge as the crowd realises it, measured between re-plans.

The network model gives every exit the same specific flow per metre of width, but how many people
an exit really passes depends on how they reach it: a 2 m exit at the end of a corridor passed
1.8 persons/m/s in the project's simulator, the same exit in the wall of a wide room 1.0
(docs/results/simulation.md). Capacity reservation plans with the capacities it is given, so a
re-planning policy measures them as it goes:

between two plans, the people who were heading to an exit and are gone have left by it. If fewer
left than were within a free walk of it (the interval times the walking speed) at the earlier plan,
people were still waiting there at the end: the exit was the bottleneck the whole time, and the
number that left per second is its capacity. Otherwise it passed everyone it could have, and its
capacity is at least that rate. An exit is measured only once its flow is established, when it
passed people in the interval before as well: before that the crowd may not have been walking the
whole interval (before the alarm, or a start between two plans), and an exit that passed nobody says
nothing of its capacity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SMOOTHING = 0.5
"""Weight of a new measurement against the previous estimate (exponential smoothing of counts per window)."""
LEAST_SHARE = 0.1
"""An exit is never planned below this share of the model's capacity: one that passed nobody for an
interval (a jam, a counterflow) is slow, not closed, and a zero capacity would stall the reservation."""


@dataclass
class DischargeMeter:
    """Exit capacities measured from the live state of successive plans.

    Arguments:
        exits: number of exits.
        speed_mps: free walking speed (how far someone walks in one re-planning interval).

    Attributes:
        capacity_ps: (E,) measured persons per second per exit (NaN until an exit was the bottleneck).
        at_least_ps: (E,) the most persons per second an exit passed without being the bottleneck.
        flowing: (E,) whether each exit passed anyone in the last interval.
    """

    exits: int
    speed_mps: float
    capacity_ps: np.ndarray = field(init=False)
    at_least_ps: np.ndarray = field(init=False)
    flowing: np.ndarray = field(init=False)
    _last: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.capacity_ps = np.full(self.exits, np.nan)
        self.at_least_ps = np.zeros(self.exits)
        self.flowing = np.zeros(self.exits, dtype=bool)

    def observe(self, time_s: float, current: np.ndarray | None) -> None:
        """Measure the interval since the last plan from who is still heading where.

        Arguments:
            time_s: now.
            current: (N,) exit each person present heads to (-1: none yet), or None at the start.
        """
        if current is None or self._last is None:
            self.__post_init__()
            return
        then, heading_then, exits_then, walk_then = self._last
        elapsed = time_s - then
        if elapsed <= 0:
            return
        left = np.maximum(heading_then - self._heading(current), 0)
        established = self.flowing & (left > 0)
        self.flowing = left > 0
        close = (exits_then >= 0) & (walk_then <= self.speed_mps * elapsed)
        near_then = self._heading(exits_then[close])
        rate = left / elapsed
        saturated = established & (left < near_then)
        known = np.isfinite(self.capacity_ps)
        smoothed = np.where(known, (1 - SMOOTHING) * self.capacity_ps + SMOOTHING * rate, rate)
        self.capacity_ps = np.where(saturated, smoothed, self.capacity_ps)
        passed_all = established & ~saturated
        self.at_least_ps = np.where(passed_all, np.maximum(self.at_least_ps, rate), self.at_least_ps)

    def record(self, time_s: float, exits: np.ndarray, walk_m: np.ndarray) -> None:
        """Remember a plan's advice: (N,) exits and each person's walking distance to theirs."""
        self._last = (time_s, self._heading(exits), np.asarray(exits), np.asarray(walk_m))

    def capacities(self, model_ps: np.ndarray) -> np.ndarray:
        """(E,) persons per second per exit: measured where an exit was the bottleneck (at least
        :data:`LEAST_SHARE` of the model's), else the model's (or more, if the exit passed more)."""
        model_ps = np.asarray(model_ps, dtype=float)
        measured = np.maximum(np.maximum(self.capacity_ps, self.at_least_ps), LEAST_SHARE * model_ps)
        return np.where(np.isfinite(self.capacity_ps), measured, np.maximum(model_ps, self.at_least_ps))

    def _heading(self, exits: np.ndarray) -> np.ndarray:
        """(E,) people per exit."""
        exits = np.asarray(exits)
        return np.bincount(exits[exits >= 0].astype(int), minlength=self.exits)[: self.exits]
