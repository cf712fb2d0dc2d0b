"""A true lower bound on egress time: earliest-arrival flow over time through the exits, and the
capacity of the floor's doors and corridors.

Each person walks from their own start to every exit at the maximum free speed along the
geodesic (the 8-connected grid distance divided by its worst-case excess over the straight
line, less one cell), and every exit passes at most ``specific_flow * width`` people per
second, with ``specific_flow`` the highest that either simulation engine reaches. Inner doors and
corridors are left unconstrained and everyone may pick any exit, so no strategy in either engine
can beat the bound: it is the earliest time at which a time-expanded flow (people -> exit at their
arrival step -> later steps -> out, one step per second) carries everyone out, found by binary search.
Inner doors and corridors enter separately (:func:`cut_bound_s`: their capacity alone, walking taking
no time), and so do the doors of every room (:func:`room_bound_s`: the same earliest-arrival flow with
the room's doors in place of the exits, each door's walk on to the nearest exit added);
:func:`lower_bound_s` is the largest of the three.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import maximum_flow

from evac.floorplan.model import room_areas
from evac.routing.field import distance_to, walking_fields
from evac.routing.gait import MAX_SPECIFIC_FLOW, MAX_WALK_SPEED_MPS, SPECIFIC_FLOW
from evac.routing.grid import GridGraph
from evac.routing.network import Closed, FloorNetwork

OCTILE_EXCESS = 1.0824
"""Most by which an 8-connected grid path exceeds the straight line (1 / cos(22.5 deg))."""
STEP_S = 1.0
"""Time step of the time-expanded flow, seconds."""
SCALE = 100
"""Flow units per person (capacities are rounded up to whole units)."""


def arrival_s(graph: GridGraph, starts: np.ndarray, *, speed_mps: float = MAX_WALK_SPEED_MPS,
              closed: np.ndarray | None = None) -> np.ndarray:
    """(E, N) earliest time each person can reach each exit (inf for closed exits)."""
    seconds = _free_walk_s(walking_fields(graph).cost[:, graph.node_at(starts)], graph, speed_mps)
    if closed is not None:
        seconds[np.asarray(closed, dtype=bool)] = np.inf
    return seconds


def exit_widths_m(graph: GridGraph) -> np.ndarray:
    """(E,) width of each exit: the longer side of its bounding box."""
    widths = []
    for region in graph.plan.exits:
        xmin, ymin, xmax, ymax = region.bounds
        widths.append(max(xmax - xmin, ymax - ymin))
    return np.array(widths)


def _free_walk_s(metres: np.ndarray, graph: GridGraph, speed_mps: float) -> np.ndarray:
    """Least walking time for grid distances ``metres`` (the grid's worst excess and one cell taken off)."""
    return np.maximum(metres / OCTILE_EXCESS - graph.plan.resolution, 0.0) / speed_mps


def room_bound_s(graph: GridGraph, starts: np.ndarray, *, speed_mps: float = MAX_WALK_SPEED_MPS,
                 specific_flow: float = MAX_SPECIFIC_FLOW, closed: np.ndarray | None = None) -> float:
    """The door bound of the floorplan's rooms (free areas that doors close off from every exit): the
    people starting in a room all pass its doors, each door passing ``specific_flow * width`` people per
    second, no earlier than their walk there from their start, and then walk at least from the door to the
    nearest open exit; the latest room to empty this way bounds the egress (0 without rooms or doors)."""
    plan = graph.plan
    if not plan.doors:
        return 0.0
    labels, rooms = room_areas(plan)
    row, col = plan.world_to_cell(np.asarray(starts, dtype=float))
    where = labels[row, col]
    exit_cost = walking_fields(graph, closed=closed).cost.min(axis=0)
    door_cells = [plan.region_cells(door) & plan.free for door in plan.doors]
    bound = 0.0
    for room in rooms[np.isin(rooms, where)]:
        rim = np.zeros(plan.shape, dtype=bool)
        inside = labels == room
        rim[1:, :] |= inside[:-1, :]; rim[:-1, :] |= inside[1:, :]; rim[:, 1:] |= inside[:, :-1]; rim[:, :-1] |= inside[:, 1:]
        doors = [k for k, cells in enumerate(door_cells) if (cells & (rim | inside)).any()]
        if not doors:
            continue
        people = graph.node_at(np.asarray(starts)[where == room])
        arrival, widths = [], []
        for k in doors:
            nodes = graph.node_of_cell[door_cells[k]]
            nodes = nodes[nodes >= 0]
            to_door = distance_to(graph, nodes)[0][people]
            onward = _free_walk_s(exit_cost[nodes].min(), graph, speed_mps)
            arrival.append(_free_walk_s(to_door, graph, speed_mps) + onward)
            xmin, ymin, xmax, ymax = plan.doors[k].bounds
            widths.append(max(xmax - xmin, ymax - ymin))
        bound = max(bound, exit_flow_bound_s(np.array(arrival), np.array(widths), specific_flow=specific_flow))
    return bound


def _carries_everyone(slot: np.ndarray, capacity: np.ndarray, slots: int) -> bool:
    """Whether people arriving at exit e in step ``slot[e, p]`` can all pass within ``slots`` steps."""
    exits, people = slot.shape
    source, sink = 0, 1
    person = 2 + np.arange(people)
    exit_step = lambda e, k: 2 + people + e * slots + k  # noqa: E731
    rows, cols, caps = [np.full(people, source)], [person], [np.full(people, SCALE)]
    for e in range(exits):
        reach = np.flatnonzero(slot[e] < slots)
        rows.append(person[reach]); cols.append(exit_step(e, slot[e, reach])); caps.append(np.full(len(reach), SCALE))
        k = np.arange(slots)
        rows.append(exit_step(e, k[:-1])); cols.append(exit_step(e, k[1:])); caps.append(np.full(slots - 1, SCALE * people))
        rows.append(exit_step(e, k)); cols.append(np.full(slots, sink)); caps.append(np.full(slots, capacity[e]))
    size = 2 + people + exits * slots
    graph = sparse.coo_matrix((np.concatenate(caps).astype(np.int32),
                               (np.concatenate(rows), np.concatenate(cols))), shape=(size, size)).tocsr()
    graph.sum_duplicates()
    return maximum_flow(graph, source, sink).flow_value >= SCALE * people


def exit_flow_bound_s(arrival: np.ndarray, widths_m: np.ndarray, *,
                      specific_flow: float = MAX_SPECIFIC_FLOW) -> float:
    """The earliest-arrival flow bound for people arriving at exits at ``arrival`` (E, N) seconds.

    A schedule that gets everyone out by time T passes everyone in steps ``<= floor(T)``, so with
    ``M`` the fewest steps that carry everyone, ``T >= M - 1``; no one is out before their own walk.
    """
    walk = float(np.min(arrival, axis=0).max())
    slot = np.where(np.isfinite(arrival), np.floor(np.minimum(arrival, 1e7) / STEP_S), np.iinfo(np.int32).max)
    slot = slot.astype(np.int64)
    capacity = np.ceil(specific_flow * np.asarray(widths_m) * STEP_S * SCALE).astype(np.int64)
    open_exits = np.isfinite(arrival).any(axis=1)
    total = arrival.shape[1] * SCALE
    lower = int(np.floor(walk / STEP_S)) + 1
    upper = max(lower, int(np.ceil((walk + total / capacity[open_exits].sum()) / STEP_S)) + 2)
    while not _carries_everyone(slot, capacity, upper):
        upper *= 2
    while lower < upper:
        middle = (lower + upper) // 2
        if _carries_everyone(slot, capacity, middle):
            upper = middle
        else:
            lower = middle + 1
    return max((upper - 1) * STEP_S, walk)


def cut_bound_s(net: FloorNetwork, xy: np.ndarray, *, specific_flow: float = MAX_SPECIFIC_FLOW,
                closed: Closed | None = None) -> float:
    """The capacity bound of the floor's doors and corridors: the least T for which, with walking taking
    no time at all, every opening passing ``specific_flow * border length * T`` people carries the crowd at ``xy``
    out (T >= people behind any cut / the cut's capacity), by binary search on static max flows."""
    supply = np.round(net.supply(xy) * SCALE).astype(np.int64)
    sink, source = net.regions, net.regions + 1
    per_second = specific_flow / SPECIFIC_FLOW  # the exits' capacities are at SPECIFIC_FLOW per step
    open_link = np.ones(len(net.src), dtype=bool) if closed is None else ~closed.regions[net.dst]
    open_exit = np.ones(len(net.exit_region), dtype=bool) if closed is None else ~closed.exits

    def carries(seconds: float) -> bool:
        rows = np.concatenate([np.full(net.regions, source), net.src[open_link], net.exit_region[open_exit]])
        cols = np.concatenate([np.arange(net.regions), net.dst[open_link], np.full(open_exit.sum(), sink)])
        per_s = np.concatenate([specific_flow * net.border_m[open_link], net.exit_capacity[open_exit] / STEP_S * per_second])
        link = np.ceil(per_s * seconds * SCALE)
        caps = np.concatenate([supply, link]).astype(np.int64)
        graph = sparse.coo_matrix((caps, (rows, cols)), shape=(net.regions + 2, net.regions + 2)).tocsr()
        graph.sum_duplicates()
        return maximum_flow(graph.astype(np.int64), source, sink).flow_value >= supply.sum()

    lower, upper = 0.0, 1.0
    while not carries(upper):
        upper *= 2
    while upper - lower > 0.1:
        middle = (lower + upper) / 2
        lower, upper = (lower, middle) if carries(middle) else (middle, upper)
    return lower


def lower_bound_s(graph: GridGraph, net: FloorNetwork, starts: np.ndarray, *, closed_exits: np.ndarray | None = None,
                  closed: Closed | None = None) -> float:
    """The largest of :func:`exit_flow_bound_s` (walks from each start, exit capacities),
    :func:`cut_bound_s` (door and corridor capacities) and :func:`room_bound_s` (rooms' doors with the walks
    to and from them): egress time no strategy in either engine beats.

    Arguments:
        graph, net: the floor's grid graph and network.
        starts: (N, 2) start positions.
        closed_exits: (E,) exits closed from t = 0, or None.
        closed: the network's share of the hazards in force from t = 0, or None.
    """
    arrival = arrival_s(graph, starts, closed=closed_exits)
    return max(exit_flow_bound_s(arrival, exit_widths_m(graph)), cut_bound_s(net, starts, closed=closed),
               room_bound_s(graph, starts, closed=closed_exits))
