"""Route-level advice from a CCRP plan: each person's exit and the door/corridor sequence to it.

CCRP (:func:`evac.routing.network.ccrp`) routes groups of people along region paths, each reserving
the capacity it uses. :func:`ccrp_routes` hands those paths out to the people of each region, in the
proportions CCRP planned them, so that a crowded room leaves by all the doors CCRP spreads it over,
not only by the one on the shortest way to its exit. A path is served as its *gates*: the borders
where it leaves the shortest way (:class:`Gates`), each a waypoint, the exit last. People keep their
path across re-plans while the new plan still has room on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from evac.routing.field import aim_targets, distance_to
from evac.routing.gait import MAX_WALK_SPEED_MPS
from evac.routing.grid import GridGraph
from evac.routing.network import STEP_S, Closed, FloorNetwork, Flow, ccrp, free_flow_s

Path = tuple[int, ...]
"""Network links from a person's region to their exit's region, in order."""
BUSY_DOOR_S = 30.0
"""A region whose people need longer than this to leave it through its links and exits, at the
model's capacities, has busy doors: nobody is sent past them off their shortest way (chosen on the
paper's map, assembly at 0.15 people/m^2)."""


@dataclass(frozen=True)
class Routes:
    """Everyone's advice from one plan.

    Attributes:
        exits: (N,) exit index per person.
        paths: per person, the links still ahead (:data:`Path`; empty when walking straight to the exit).
        gates: per person, the links of ``paths`` served as waypoints, in order.
    """

    exits: np.ndarray
    paths: list[Path]
    gates: list[Path]


@dataclass
class Gates:
    """Which links of a path are served as waypoints: the fewest after which the shortest way (on the
    region network, centre - border midpoint - centre) still follows the path.

    Arguments:
        net: the floor network.
    """

    net: FloorNetwork
    _pred: np.ndarray = field(init=False, repr=False)
    _cache: dict[tuple[int, int, Path], Path] = field(default_factory=dict, repr=False)
    _ways: dict[tuple[int, int], frozenset[int]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        net, sinks = self.net, self.net.regions + np.arange(len(self.net.exit_region))
        walk = (np.linalg.norm(net.centres[net.src] - net.gate_xy, axis=1)
                + np.linalg.norm(net.gate_xy - net.centres[net.dst], axis=1))
        out = net.exit_steps.astype(float) * MAX_WALK_SPEED_MPS + 1e-3
        rows, cols = np.concatenate([net.src, net.exit_region]), np.concatenate([net.dst, sinks])
        size = net.regions + len(net.exit_region)
        graph = sparse.coo_matrix((np.concatenate([walk, out]) + 1e-6, (rows, cols)), shape=(size, size)).tocsr()
        _, self._pred = dijkstra(graph, directed=True, return_predecessors=True)

    def of(self, source: int, exit_index: int, path: Path) -> Path:
        """The links of ``path`` (from region ``source`` to exit ``exit_index``) served as waypoints."""
        key = (source, exit_index, path)
        if key not in self._cache:
            self._cache[key] = self._decimate(source, exit_index, path)
        return self._cache[key]

    def shortest_way(self, source: int, exit_index: int) -> frozenset[int]:
        """The regions that the shortest way from region ``source`` out through exit ``exit_index`` enters."""
        key = (source, exit_index)
        if key not in self._ways:
            node, regions = self._pred[source, self.net.regions + exit_index], set()
            while node >= 0 and node != source:
                regions.add(int(node))
                node = self._pred[source, node]
            self._ways[key] = frozenset(regions)
        return self._ways[key]

    def _decimate(self, source: int, exit_index: int, path: Path) -> Path:
        net = self.net
        seq = [source, *(int(net.dst[k]) for k in path), net.regions + exit_index]
        kept: list[int] = []
        anchor, j = 0, 1
        while j < len(seq):
            if self._pred[seq[anchor], seq[j]] == seq[j - 1]:
                j += 1
            elif j - 1 > anchor:  # the shortest way from the anchor leaves the path after seq[j - 1]
                kept.append(path[j - 2])
                anchor = j - 1
            elif j < len(seq) - 1:  # not even the next hop is the shortest way: serve it
                kept.append(path[j - 1])
                anchor, j = j, j + 1
            else:  # the last hop, out through the exit, is always walked
                break
        return tuple(kept)


@dataclass
class GateFields:
    """The shortest way to each gate's border cells on its far side, per gate (computed when first asked).

    Arguments:
        graph: the grid graph people walk on; net: the floor network (on the same floorplan or a finer one).
    """

    graph: GridGraph
    net: FloorNetwork
    _fields: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def next_node(self, link: int) -> np.ndarray:
        """(n,) next node on the way to ``link``'s border (-1 on it)."""
        return self._field(link)[0]

    def target(self, link: int) -> np.ndarray:
        """(n,) node a person at each node aims at on the way (``LOOKAHEAD_M`` down it)."""
        return self._field(link)[1]

    def walk(self, link: int, start: int) -> np.ndarray:
        """Nodes from ``start`` to ``link``'s border."""
        step, nodes = self.next_node(link), [start]
        while step[nodes[-1]] >= 0:
            nodes.append(int(step[nodes[-1]]))
        return np.array(nodes)

    def border_xy(self, link: int) -> np.ndarray:
        """(k, 2) world centres of the cells of the link's far region touching its near region (4-neighbours)."""
        labels, near, far = self.net.labels, self.net.src[link], self.net.dst[link]
        padded = np.pad(labels, 1, constant_values=-1)
        touches = np.zeros(labels.shape, dtype=bool)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            touches |= padded[1 + dr:padded.shape[0] - 1 + dr, 1 + dc:padded.shape[1] - 1 + dc] == near
        cells = np.argwhere((labels == far) & touches)
        return self.net.plan.cell_to_world(cells[:, 0], cells[:, 1])

    def _field(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        if link not in self._fields:
            graph = self.graph
            sources = np.unique(graph.node_at(self.border_xy(link)))
            _, next_node = distance_to(graph, sources[sources >= 0])
            self._fields[link] = (next_node, aim_targets(graph, next_node))
        return self._fields[link]


def ahead(net: FloorNetwork, links: Path, region: int) -> Path:
    """The links of a path (or its gates) still ahead of someone in ``region``: those after the last one
    into it (all of them if none leads there)."""
    passed = [k for k, link in enumerate(links) if net.dst[link] == region]
    return links[passed[-1] + 1:] if passed else links


def _quotas(people: int, shares: dict) -> dict:
    """Whole numbers of people per key proportional to ``shares`` (largest remainder)."""
    keys = list(shares)
    raw = np.array([shares[k] for k in keys])
    raw = raw / raw.sum() * people
    whole = np.floor(raw).astype(int)
    for k in np.argsort(-(raw - whole))[: people - whole.sum()]:
        whole[k] += 1
    return dict(zip(keys, whole.tolist()))


def ccrp_routes(net: FloorNetwork, gates: Gates, xy: np.ndarray, exit_cost: np.ndarray, *,
                current: np.ndarray | None = None, paths: list[Path] | None = None,
                closed: Closed | None = None, by_path: bool = True) -> Routes:
    """Everyone's exit and path from a CCRP plan of the crowd at ``xy``.

    Each region's people are split over CCRP's paths from it (over its exits only, if not ``by_path``)
    in the proportions of CCRP's groups. Within a region, people already on a planned path (heading
    to a planned exit) with room in its quota keep it; the rest take the paths whose first door is
    nearest to them (the exits cheapest for them). Nobody is sent on a walk longer than the plan's
    predicted egress time (:func:`_within_predicted_egress`), nor past a busy door off their
    shortest way (:func:`_clear_of_busy_doors`).

    Arguments:
        net: the floor network; gates: its waypoint rule.
        xy: (N, 2) positions.
        exit_cost: (E, N) walking distance from each person to each exit.
        current: (N,) exits people are heading to now (-1: none yet), or None.
        paths: per person, the links still ahead on their current path, or None.
        closed: links that hazards close, or None.
        by_path: hand out CCRP's paths (else only its exit split, everyone walking the shortest way).
    """
    region = net.region_of(xy)
    flows = ccrp(net, net.supply(xy), closed=closed)
    shares: dict[int, dict[tuple[int, Path], float]] = {}
    for flow in flows:
        key = (flow.exit, flow.links if by_path else ())
        split = shares.setdefault(flow.source, {})
        split[key] = split.get(key, 0.0) + flow.people
    exits = np.full(len(xy), -1)
    chosen: list[Path] = [()] * len(xy)
    for source, split in shares.items():
        members = np.flatnonzero(region == source)
        quota = _quotas(len(members), split)
        if current is not None:
            for person in members:
                key = (int(current[person]), paths[person] if by_path and paths is not None else ())
                if quota.get(key, 0) > 0:
                    exits[person], chosen[person] = key
                    quota[key] -= 1
        cost = {key: _path_cost(net, key, xy[members], exit_cost[:, members]) for key in quota}
        for key in sorted(quota, key=lambda k: cost[k].mean()):
            free = np.flatnonzero(exits[members] < 0)
            for k in free[np.argsort(cost[key][free])[: quota[key]]]:
                exits[members[k]], chosen[members[k]] = key
    unplanned = exits < 0  # people CCRP could not route, in a region walled in by closed areas
    exits[unplanned] = exit_cost[:, unplanned].argmin(axis=0)
    planned = exits.copy()
    if flows:
        exits = _within_predicted_egress(net, flows, exit_cost, exits)
        exits = _clear_of_busy_doors(net, gates, region, exits, chosen, exit_cost)
    chosen = [p if exits[i] == planned[i] else () for i, p in enumerate(chosen)]
    served = [gates.of(int(region[i]), int(exits[i]), p) if p else () for i, p in enumerate(chosen)]
    return Routes(exits=exits, paths=chosen, gates=served)


def _clear_of_busy_doors(net: FloorNetwork, gates: Gates, region: np.ndarray, exits: np.ndarray,
                         chosen: list[Path], exit_cost: np.ndarray) -> np.ndarray:
    """``exits``, except that whoever would pass in front of another region's busy doors (into a region
    that a busy region's links lead to, :data:`BUSY_DOOR_S`) where their shortest way does not pass
    goes to their nearest exit.

    There a room's stream meets the corridor's, and each slows the other: an interaction the network
    model, whose links pass people independently, does not represent. A busy room's own people may
    still be sent out by any of its doors.
    """
    supply = np.bincount(region[region >= 0], minlength=net.regions)
    out_ps = (np.bincount(net.src, net.capacity, minlength=net.regions)
              + np.bincount(net.exit_region, net.exit_capacity, minlength=net.regions)) / STEP_S
    busy = np.flatnonzero(supply > BUSY_DOOR_S * out_ps)
    if not len(busy):
        return exits
    fronts = {int(b): set(net.dst[net.src == b].tolist()) for b in busy}
    nearest = exit_cost.argmin(axis=0)
    cleared = exits.copy()
    for person in np.flatnonzero((exits != nearest) & (region >= 0)):
        source, planned = int(region[person]), int(exits[person])
        ahead = {int(net.dst[k]) for k in chosen[person]} if chosen[person] else gates.shortest_way(source, planned)
        ahead -= gates.shortest_way(source, int(nearest[person]))
        if any(ahead & front for room, front in fronts.items() if room != source):
            cleared[person] = nearest[person]
    return cleared


def _path_cost(net: FloorNetwork, key: tuple[int, Path], xy: np.ndarray, exit_cost: np.ndarray) -> np.ndarray:
    """How far each person is from a path's start: to its first door (straight line), or to its exit."""
    exit_index, path = key
    if path:
        return np.linalg.norm(xy - net.gate_xy[path[0]], axis=1)
    return exit_cost[exit_index]


def _within_predicted_egress(net: FloorNetwork, flows: list[Flow], exit_cost: np.ndarray,
                             exits: np.ndarray) -> np.ndarray:
    """``exits``, except that whoever would walk longer than the plan's predicted egress time goes
    to their nearest exit. That time is the farthest person's walk to their nearest exit plus the
    queueing the plan predicts (its last arrival minus the latest free-flow time of any group), so
    when nothing queues nobody is sent on a detour longer than the walk that ends the evacuation."""
    free_flow = free_flow_s(net)
    queueing_s = max(f.arrival_s for f in flows) - max(free_flow[f.source] for f in flows)
    longest_m = exit_cost.min(axis=0).max() + max(queueing_s, 0.0) * MAX_WALK_SPEED_MPS
    too_far = exit_cost[exits, np.arange(len(exits))] > longest_m + 1e-9
    return np.where(too_far, exit_cost.argmin(axis=0), exits)
