"""Routing strategies: which exit each person is sent to, and the field they follow there.

- ``nearest``: shortest walking distance (the baseline).
- ``paper``: the paper's congestion-aware route, cost ``beta*dist + (1-beta)*density``
  on the density map at t = 0 (beta 0.5, gamma 5), never changed.
- ``paper-replan``: the same cost re-planned every few seconds on the live density
  map; a person changes exit only if the new best is cheaper than their current
  exit by the hysteresis fraction.
- ``reserve`` (ours): capacity reservation over time on the floor's room/corridor
  network (CCRP, Lu, George & Shekhar 2005): people are routed one group at a
  time, each group reserving the door and corridor capacity it will use when it
  gets there, so later groups see the queues earlier advice creates. Re-planned
  from live positions; people keep their exit unless the new plan needs the change,
  and nobody is sent on a walk longer than the plan's predicted egress time (the
  farthest person's walk to their nearest exit plus the queueing CCRP predicts), so
  with nothing queueing there are no detours beyond the walk that ends the evacuation.
- ``best``: the strategy the project recommends: ``reserve``, the fastest in our
  measurements (see README, "Crowd simulation").
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from evac.core.errors import EvacError
from evac.density.kernel import GAMMA
from evac.routing.grid import BETA, GridGraph
from evac.routing.resolution import PeopleGrid, people_grid
from evac.sim.fields import ExitFields, distance_fields, walking_fields
from evac.sim.network import FloorNetwork, build_network, ccrp_exits


class StrategyError(EvacError):
    """An unknown strategy name."""


class StrategyName(str, enum.Enum):
    """Names accepted by ``evac simulate --strategy``."""

    NEAREST = "nearest"
    PAPER = "paper"
    PAPER_REPLAN = "paper-replan"
    RESERVE = "reserve"
    BEST = "best"


RECOMMENDED = StrategyName.RESERVE
"""What ``best`` resolves to (and what the server should use by default)."""


@dataclass(frozen=True)
class RoutePlan:
    """A strategy's advice for the people still inside.

    Attributes:
        exits: (N,) exit index for each person.
        fields: the per-exit fields people follow to their exit.
    """

    exits: np.ndarray
    fields: ExitFields


def live_density(people: PeopleGrid, xy: np.ndarray, *, gamma: float) -> np.ndarray:
    """The paper's density map for people at ``xy``, as the deployed server would compute it (on the
    floorplan's people-sized grid), on the floorplan's own grid."""
    from evac.density import density_grid

    return people.to_fine(density_grid(people.plan, xy, gamma=gamma))


class Strategy:
    """Base class: ``plan(xy, current)`` gives a :class:`RoutePlan`; re-planned every ``replan_every_s``.

    Arguments:
        graph: the floorplan's grid graph.
    """

    name: str = ""
    replan_every_s: float | None = None

    def __init__(self, graph: GridGraph) -> None:
        self.graph = graph
        self.distance = distance_fields(graph)

    def plan(self, xy: np.ndarray, current: np.ndarray | None) -> RoutePlan:
        """Advice for people at ``xy`` (N, 2) now heading to ``current`` (None at t = 0)."""
        raise NotImplementedError


class Nearest(Strategy):
    """Shortest walking distance to any exit."""

    name = StrategyName.NEAREST.value

    def plan(self, xy: np.ndarray, current: np.ndarray | None) -> RoutePlan:
        return RoutePlan(exits=self.distance.best_exit(self.graph.node_at(xy)), fields=self.distance)


class Paper(Strategy):
    """The paper's density-aware cost on the density map; re-planned with hysteresis if ``replan_every_s``.

    Arguments:
        graph: the floorplan's grid graph.
        beta: weight of distance against density.
        gamma: the density map's gain.
        replan_every_s: re-planning period (None: plan once at t = 0).
        hysteresis: a person switches only if the new exit is this fraction cheaper.
    """

    def __init__(self, graph: GridGraph, *, beta: float = BETA, gamma: float = GAMMA,
                 replan_every_s: float | None = None, hysteresis: float = 0.1) -> None:
        super().__init__(graph)
        self.people = people_grid(graph.plan, graph=graph)
        self.beta, self.gamma, self.hysteresis = beta, gamma, hysteresis
        self.replan_every_s = replan_every_s
        self.name = (StrategyName.PAPER_REPLAN if replan_every_s else StrategyName.PAPER).value

    def plan(self, xy: np.ndarray, current: np.ndarray | None) -> RoutePlan:
        density = live_density(self.people, xy, gamma=self.gamma)
        fields = walking_fields(self.graph, density, beta=self.beta)
        nodes = self.graph.node_at(xy)
        best = fields.best_exit(nodes)
        if current is None:
            return RoutePlan(exits=best, fields=fields)
        keep = fields.cost[best, nodes] >= (1.0 - self.hysteresis) * fields.cost[current, nodes]
        return RoutePlan(exits=np.where(keep, current, best), fields=fields)


class Reserve(Strategy):
    """Ours: capacity reservation over time (CCRP) on the room/corridor network.

    Arguments:
        graph: the floorplan's grid graph.
        network: the floor's network model (built from the graph's floorplan if None).
        replan_every_s: re-planning period from live positions.
    """

    name = StrategyName.RESERVE.value

    def __init__(self, graph: GridGraph, *, network: FloorNetwork | None = None,
                 replan_every_s: float | None = 5.0) -> None:
        super().__init__(graph)
        self.network = network or build_network(graph.plan)
        self.replan_every_s = replan_every_s

    def plan(self, xy: np.ndarray, current: np.ndarray | None) -> RoutePlan:
        exits = ccrp_exits(self.network, xy, self.distance.cost[:, self.graph.node_at(xy)], current=current)
        return RoutePlan(exits=exits, fields=self.distance)


def resolve(name: str) -> StrategyName:
    """The strategy called ``name``, with ``best`` resolved to :data:`RECOMMENDED`.

    Raises:
        StrategyError: for an unknown name.
    """
    try:
        chosen = StrategyName(name)
    except ValueError:
        known = ", ".join(s.value for s in StrategyName)
        raise StrategyError(f"unknown strategy {name!r}; choose one of: {known}") from None
    return RECOMMENDED if chosen is StrategyName.BEST else chosen


def make_strategy(name: str, graph: GridGraph, *, network: FloorNetwork | None = None) -> Strategy:
    """The strategy called ``name`` (see :class:`StrategyName`) on ``graph``.

    Raises:
        StrategyError: for an unknown name.
    """
    chosen = resolve(name)
    if chosen is StrategyName.NEAREST:
        return Nearest(graph)
    if chosen is StrategyName.PAPER:
        return Paper(graph)
    if chosen is StrategyName.PAPER_REPLAN:
        return Paper(graph, replan_every_s=5.0)

    return Reserve(graph, network=network)
