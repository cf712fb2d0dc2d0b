"""Advice policies: which exit each person is sent to, and the per-exit fields they follow there.

One policy object serves ``evac serve`` and ``evac simulate`` alike. Given the live state (positions,
optional velocities, the hazards in force, the time) :meth:`Policy.plan` returns every person's exit
and the fields whose routes lead there; a person keeps their exit across re-plans unless the policy
needs to move them (their exit closed, or the plan needs the change).

- ``nearest``: shortest walking distance (the baseline). In simulated scenarios these people know of
  a hazard only when they see it (``informed = False``); ``nearest-informed`` knows from the start.
- ``paper``: the paper's congestion-aware route, cost ``beta*dist + (1-beta)*density``
  on the density map at t = 0 (beta 0.5, gamma 5), never changed.
- ``paper-replan``: the same cost re-planned every few seconds on the live density
  map; a person changes exit only if the new best is cheaper than their current
  exit by the hysteresis fraction.
- ``reserve``: capacity reservation over time on the floor's room/corridor
  network (CCRP, Lu, George & Shekhar 2005, :mod:`evac.routing.network`): people are routed one group
  at a time, each group reserving the door and corridor capacity it will use when it
  gets there, so later groups see the queues earlier advice creates. Re-planned
  from live positions with the exit capacities the crowd has realised so far
  (:mod:`evac.routing.discharge`); people keep their exit unless the new plan needs the change,
  and nobody is sent on a walk longer than the plan's predicted egress time.
- ``reserve-paths``: the same plan handed out as paths, not only exits (:mod:`evac.routing.paths`): each
  person gets CCRP's door/corridor sequence, served as waypoints, so a crowded room leaves by every
  door the plan spreads it over.
- ``best``: the policy the project recommends and ``evac serve`` serves by default (:data:`RECOMMENDED`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

import numpy as np

from evac.core.errors import EvacError
from evac.density.kernel import GAMMA
from evac.routing.field import ExitFields, walking_fields
from evac.routing.discharge import DischargeMeter
from evac.routing.gait import MAX_WALK_SPEED_MPS
from evac.routing.grid import BETA, GridGraph
from evac.routing.hazards import Closure
from evac.routing.network import STEP_S, FloorNetwork, build_network, closed_parts
from evac.routing.paths import Gates, Path, ccrp_routes
from evac.routing.resolution import PeopleGrid, people_grid


class PolicyError(EvacError):
    """An unknown policy name."""


class PolicyName(str, enum.Enum):
    """Names accepted by ``evac simulate --strategy`` and ``evac serve --policy``."""

    NEAREST = "nearest"
    NEAREST_INFORMED = "nearest-informed"
    PAPER = "paper"
    PAPER_REPLAN = "paper-replan"
    RESERVE = "reserve"
    RESERVE_PATHS = "reserve-paths"
    BEST = "best"


RECOMMENDED = PolicyName.RESERVE_PATHS
"""What ``best`` resolves to: the fastest policy in the measurements (docs/results/simulation.md)."""
REPLAN_EVERY_S = 20.0
"""Re-planning period of the re-planning policies, seconds: in simulation, and ``evac serve``'s default (a
hazard re-plans at once). Chosen for ``best`` on crowds of seeds 100-103, against 5 s and 10 s: the school's
assembly at 0.15 in JuPedSim +3.2 % / -2.9 % / -6.0 % against nearest (5 / 10 / 20 s), the school's blocked
exit at 0.06 in the project's simulator -9.0 / -13.5 / -16.5 %, its uniform crowd at 0.15 -16.1 / -17.7 /
-17.9 %; the paper's map's blocked exit at 0.15 -9.0 / -9.3 / -7.9 % (docs/results/simulation.md)."""


@dataclass(frozen=True, kw_only=True)
class LiveState:
    """What a policy plans from.

    Attributes:
        xy: (N, 2) positions on walkable floor, world metres.
        current: (N,) exit each person is heading to now (-1: none yet), or None at the start.
        closure: the hazards in force, compiled on the policy's graph (None: none).
        time_s: time since the start of the evacuation, seconds.
        velocity: (N, 2) velocities in m/s, or None when not known.
        paths: per person, the network links still ahead on their current path (route-level policies),
            or None.
        measured: False for a plan that only places people who arrived since the last re-plan (the
            server's newcomers): a re-planning policy's exit meter neither measures the interval nor
            remembers the plan, whose advice the others do not take.
    """

    xy: np.ndarray
    current: np.ndarray | None = None
    paths: list[Path] | None = None
    closure: Closure | None = None
    time_s: float = 0.0
    velocity: np.ndarray | None = None
    measured: bool = True


@dataclass(frozen=True)
class Advice:
    """A policy's advice for the people of a :class:`LiveState`.

    Attributes:
        exits: (N,) exit index for each person.
        fields: the per-exit fields whose routes lead people to their exit.
        paths: per person, the network links of their path (route-level policies; None: everyone walks
            the shortest way to their exit).
        gates: per person, the links of ``paths`` served as waypoints (:class:`evac.routing.paths.Gates`):
            walk through each gate's border in turn, then the shortest way to the exit.
    """

    exits: np.ndarray
    fields: ExitFields
    paths: list[Path] | None = None
    gates: list[Path] | None = None


def live_density(people: PeopleGrid, xy: np.ndarray, *, gamma: float) -> np.ndarray:
    """The paper's density map for people at ``xy``, as the server computes it (on the floorplan's
    people-sized grid), on the floorplan's own grid."""
    from evac.density import density_grid

    return people.to_fine(density_grid(people.plan, xy, gamma=gamma))


class Policy:
    """Base class: :meth:`plan` gives an :class:`Advice`; simulations re-plan every ``replan_every_s``.

    Arguments:
        graph: the floorplan's grid graph.

    Attributes:
        informed: whether, in simulated scenarios, its people know the hazards from when they start
            (True for served advice); uninformed people see a closed exit only when near it.
    """

    name: str = ""
    replan_every_s: float | None = None
    informed: bool = True

    def __init__(self, graph: GridGraph) -> None:
        self.graph = graph
        self._distance: tuple[tuple[str, ...], ExitFields] | None = None

    def distance(self, closure: Closure | None) -> ExitFields:
        """Walking distance (m) to every open exit, around closed areas (cached per closure)."""
        key = () if closure is None else closure.key
        if self._distance is None or self._distance[0] != key:
            fields = walking_fields(self.graph, **_hazard_arguments(self.graph, closure))
            self._distance = (key, fields)
        return self._distance[1]

    def plan(self, state: LiveState) -> Advice:
        """Advice for the people of ``state``."""
        raise NotImplementedError


def _hazard_arguments(graph: GridGraph, closure: Closure | None) -> dict:
    """``walking_fields`` keywords for a closure."""
    if closure is None:
        return {}
    return {"penalty": closure.penalty(graph.plan.resolution), "closed": closure.closed_exits}


def keep_open(current: np.ndarray | None, fields: ExitFields, nodes: np.ndarray) -> np.ndarray:
    """(N,) True where a person already heads to an exit they can still reach."""
    if current is None:
        return np.zeros(len(nodes), dtype=bool)
    current = np.asarray(current)
    valid = current >= 0
    reachable = np.isfinite(fields.cost[np.maximum(current, 0), nodes])
    return valid & reachable


class Nearest(Policy):
    """Shortest walking distance to any open exit; people keep theirs while it stays open.

    Arguments:
        graph: the floorplan's grid graph.
        informed: whether simulated people know the hazards from the start (``nearest-informed``).
    """

    def __init__(self, graph: GridGraph, *, informed: bool = False) -> None:
        super().__init__(graph)
        self.informed = informed
        self.name = (PolicyName.NEAREST_INFORMED if informed else PolicyName.NEAREST).value

    def plan(self, state: LiveState) -> Advice:
        fields = self.distance(state.closure)
        nodes = self.graph.node_at(state.xy)
        keep = keep_open(state.current, fields, nodes)
        exits = np.where(keep, state.current if state.current is not None else -1, fields.best_exit(nodes))
        return Advice(exits=exits, fields=fields)


class Paper(Policy):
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
        self.name = (PolicyName.PAPER_REPLAN if replan_every_s else PolicyName.PAPER).value

    def plan(self, state: LiveState) -> Advice:
        density = live_density(self.people, state.xy, gamma=self.gamma)
        fields = walking_fields(self.graph, density, beta=self.beta, **_hazard_arguments(self.graph, state.closure))
        nodes = self.graph.node_at(state.xy)
        best = fields.best_exit(nodes)
        keep = keep_open(state.current, fields, nodes)
        if state.current is not None:
            current = np.maximum(state.current, 0)
            keep &= fields.cost[best, nodes] >= (1.0 - self.hysteresis) * fields.cost[current, nodes]
        return Advice(exits=np.where(keep, state.current if state.current is not None else -1, best),
                      fields=fields)


class Reserve(Policy):
    """Capacity reservation over time (CCRP) on the room/corridor network.

    Arguments:
        graph: the floorplan's grid graph.
        network: the floor's network model (built from the graph's floorplan if None).
        replan_every_s: re-planning period from live positions.
        by_path: hand out CCRP's paths as waypoints (``reserve-paths``), not only its exits.

    Attributes:
        meter: the exits' measured discharge, which replaces the model's exit capacities once measured.
    """

    def __init__(self, graph: GridGraph, *, network: FloorNetwork | None = None,
                 replan_every_s: float | None = REPLAN_EVERY_S, by_path: bool = False) -> None:
        super().__init__(graph)
        self.network = network or build_network(graph.plan)
        self.meter = DischargeMeter(exits=len(graph.plan.exits), speed_mps=MAX_WALK_SPEED_MPS)
        self.gates = Gates(self.network)
        self.replan_every_s, self.by_path = replan_every_s, by_path
        self.name = (PolicyName.RESERVE_PATHS if by_path else PolicyName.RESERVE).value
        self._node_xy = graph.node_xy(np.arange(graph.nodes))

    def plan(self, state: LiveState) -> Advice:
        fields = self.distance(state.closure)
        closed = None
        if state.closure is not None:
            closed = closed_parts(self.network, state.closure.closed_exits, self._node_xy, state.closure.blocked)
        nodes = self.graph.node_at(state.xy)
        walk = fields.cost[:, nodes]
        if state.measured:
            self.meter.observe(state.time_s, state.current)
        net = replace(self.network, exit_capacity=self.meter.capacities(self.network.exit_capacity / STEP_S) * STEP_S)
        routes = ccrp_routes(net, self.gates, state.xy, walk, current=state.current, paths=state.paths,
                             closed=closed, by_path=self.by_path)
        if state.measured:
            self.meter.record(state.time_s, routes.exits, walk[routes.exits, np.arange(len(nodes))])
        if not self.by_path:
            return Advice(exits=routes.exits, fields=fields)
        return Advice(exits=routes.exits, fields=fields, paths=routes.paths, gates=routes.gates)


def resolve(name: str) -> PolicyName:
    """The policy called ``name``, with ``best`` resolved to :data:`RECOMMENDED`.

    Raises:
        PolicyError: for an unknown name.
    """
    try:
        chosen = PolicyName(name)
    except ValueError:
        known = ", ".join(s.value for s in PolicyName)
        raise PolicyError(f"unknown policy {name!r}; choose one of: {known}") from None
    return RECOMMENDED if chosen is PolicyName.BEST else chosen


def make_policy(name: str, graph: GridGraph, *, network: FloorNetwork | None = None, beta: float = BETA,
                gamma: float = GAMMA) -> Policy:
    """The policy called ``name`` (see :class:`PolicyName`) on ``graph``; ``beta`` and ``gamma`` set the
    paper's step cost.

    Raises:
        PolicyError: for an unknown name.
    """
    chosen = resolve(name)
    if chosen in (PolicyName.NEAREST, PolicyName.NEAREST_INFORMED):
        return Nearest(graph, informed=chosen is PolicyName.NEAREST_INFORMED)
    if chosen is PolicyName.PAPER:
        return Paper(graph, beta=beta, gamma=gamma)
    if chosen is PolicyName.PAPER_REPLAN:
        return Paper(graph, beta=beta, gamma=gamma, replan_every_s=REPLAN_EVERY_S)
    return Reserve(graph, network=network, by_path=chosen is PolicyName.RESERVE_PATHS)
