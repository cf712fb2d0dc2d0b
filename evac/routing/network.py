"""The floor as a flow network: rooms and corridor segments as nodes, their openings as capacitated edges.

Nodes come from a watershed of the walkable area's clearance (distance to the
nearest wall), so region borders fall on the necks: doors and corridor
narrowings. The width of a border's opening gives its capacity, ``specific_flow``
persons per metre per second; walking between region centres takes ``distance / speed``.

On this network :func:`ccrp` routes everyone by capacity reservation over time (CCRP), the core
of the ``reserve`` policies (:mod:`evac.routing.paths` hands its paths out to people). Hazards close
links: a closed exit leaves the network, and no link leads into a region that is
mostly a closed area (people inside can still leave it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra
from skimage.feature import peak_local_max
from skimage.segmentation import watershed

from evac.floorplan.model import Floorplan
from evac.routing.gait import MAX_WALK_SPEED_MPS, SPECIFIC_FLOW

STEP_S = 1.0
"""Time step of the time-expanded network, seconds."""
REGION_SPACING_M = 4.0
"""Minimum distance between watershed seeds: roughly the size of a corridor segment."""


@dataclass(frozen=True)
class FloorNetwork:
    """Regions of the floor and the directed, capacitated links between them.

    Attributes:
        plan: the floorplan.
        labels: (rows, cols) region index of each free cell (-1 in walls).
        centres: (K, 2) world centre of each region.
        area_m2: (K,) region areas.
        src, dst: (L,) directed links between regions (both directions are listed).
        capacity: (L,) persons per step through each link.
        steps: (L,) steps to walk from one region centre to the other.
        gate_xy: (L, 2) world midpoint of each link's border (where a route through it is served a waypoint).
        width_m: (L,) opening width of each link: the cells on the narrower side of its border.
        border_m: (L,) border length of each link: its cell adjacencies (>= ``width_m``; a staircase
            border counts more than its opening, so capacities from it never understate a link).
        exit_region: (E,) region holding each exit.
        exit_capacity: (E,) persons per step through each exit.
        exit_steps: (E,) steps from the region centre out through the exit.
    """

    plan: Floorplan
    labels: np.ndarray
    centres: np.ndarray
    area_m2: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    capacity: np.ndarray
    steps: np.ndarray
    gate_xy: np.ndarray
    width_m: np.ndarray
    border_m: np.ndarray
    exit_region: np.ndarray
    exit_capacity: np.ndarray
    exit_steps: np.ndarray

    @property
    def regions(self) -> int:
        """Number of regions (nodes)."""
        return len(self.centres)

    def region_of(self, xy: np.ndarray) -> np.ndarray:
        """Region index under each world point (-1 in walls)."""
        row, col = self.plan.world_to_cell(xy)
        return self.labels[row, col]

    def supply(self, xy: np.ndarray) -> np.ndarray:
        """(K,) number of people in each region."""
        return np.bincount(self.region_of(xy), minlength=self.regions).astype(float)


def _segment(plan: Floorplan) -> np.ndarray:
    """Watershed labels 0..K-1 of the free cells (-1 in walls)."""
    clearance = ndimage.distance_transform_edt(plan.free)
    spacing = max(1, int(round(REGION_SPACING_M / plan.resolution / 2)))
    seeds = peak_local_max(clearance, min_distance=spacing, labels=plan.free.astype(int), exclude_border=False)
    markers = np.zeros(plan.shape, dtype=int)
    markers[seeds[:, 0], seeds[:, 1]] = np.arange(1, len(seeds) + 1)
    labels = watershed(-clearance, markers, mask=plan.free)
    unreached = plan.free & (labels == 0)  # free islands without a seed get one region each
    islands, count = ndimage.label(unreached)
    labels = np.where(unreached, islands + labels.max(), labels)
    _, dense = np.unique(labels, return_inverse=True)
    return np.where(plan.free, dense.reshape(labels.shape) - 1, -1)


def _borders(plan: Floorplan, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of neighbouring regions and, for each: opening width (m), border length (m), border midpoint
    (world).

    The border length counts the cell adjacencies across the border, so a staircase border across a
    2-cell door counts 3; the opening width counts the cells on the border's narrower side (2 there).
    """
    pairs, points, sides = [], [], []
    cell = np.arange(labels.size).reshape(labels.shape)
    for a, b, ca, cb, (rows, cols) in (
        (labels[:, :-1], labels[:, 1:], cell[:, :-1], cell[:, 1:], np.mgrid[0:labels.shape[0], 0:labels.shape[1] - 1]),
        (labels[:-1, :], labels[1:, :], cell[:-1, :], cell[1:, :], np.mgrid[0:labels.shape[0] - 1, 0:labels.shape[1]]),
    ):
        cross = (a >= 0) & (b >= 0) & (a != b)
        low_first = (a < b)[cross]
        pairs.append(np.stack([np.minimum(a, b)[cross], np.maximum(a, b)[cross]], axis=1))
        points.append(plan.cell_to_world(rows[cross], cols[cross]))
        first, second = ca[cross], cb[cross]
        sides.append(np.stack([np.where(low_first, first, second), np.where(low_first, second, first)], axis=1))
    pairs, points, sides = np.concatenate(pairs), np.concatenate(points), np.concatenate(sides)
    unique, inverse, counts = np.unique(pairs, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    mid = np.stack([np.bincount(inverse, points[:, k]) / counts for k in range(2)], axis=1)
    side_cells = [np.bincount(np.unique(np.stack([inverse, sides[:, k]], axis=1), axis=0)[:, 0], minlength=len(unique))
                  for k in range(2)]
    return unique, np.minimum(*side_cells) * plan.resolution, counts * plan.resolution, mid


def build_network(plan: Floorplan, *, specific_flow: float = SPECIFIC_FLOW,
                  speed: float = MAX_WALK_SPEED_MPS) -> FloorNetwork:
    """The region network of a floorplan.

    Arguments:
        plan: the floorplan.
        specific_flow: persons per metre per second through an opening.
        speed: free walking speed, m/s.
    """
    labels = _segment(plan)
    regions = int(labels.max()) + 1
    rc = np.argwhere(labels >= 0)
    xy = plan.cell_to_world(rc[:, 0], rc[:, 1])
    which = labels[rc[:, 0], rc[:, 1]]
    count = np.bincount(which, minlength=regions)
    centres = np.stack([np.bincount(which, xy[:, k], minlength=regions) / count for k in range(2)], axis=1)
    pairs, width, border, mid = _borders(plan, labels)
    walk = (np.linalg.norm(centres[pairs[:, 0]] - mid, axis=1) + np.linalg.norm(centres[pairs[:, 1]] - mid, axis=1))
    steps = np.maximum(np.round(walk / speed / STEP_S), 1).astype(int)
    capacity = specific_flow * width * STEP_S
    exit_region, exit_capacity, exit_steps = [], [], []
    for index, region in enumerate(plan.exits):
        cells = np.argwhere(plan.exit_mask() == index)
        under = labels[cells[:, 0], cells[:, 1]]
        if (under >= 0).any():
            holder = np.bincount(under[under >= 0]).argmax()  # the region most of its free cells lie in
        else:  # an exit thinner than a cell of a coarsened plan: the region of the free cell nearest to it
            free_rc = np.argwhere(labels >= 0)
            nearest = np.argmin(np.linalg.norm(plan.cell_to_world(free_rc[:, 0], free_rc[:, 1]) - region.centre, axis=1))
            holder = labels[free_rc[nearest, 0], free_rc[nearest, 1]]
        xmin, ymin, xmax, ymax = region.bounds
        exit_region.append(holder)
        exit_capacity.append(specific_flow * max(xmax - xmin, ymax - ymin) * STEP_S)
        exit_steps.append(int(round(np.linalg.norm(centres[holder] - region.centre) / speed / STEP_S)))
    return FloorNetwork(
        plan=plan, labels=labels, centres=centres, area_m2=count * plan.resolution**2,
        src=np.concatenate([pairs[:, 0], pairs[:, 1]]), dst=np.concatenate([pairs[:, 1], pairs[:, 0]]),
        capacity=np.concatenate([capacity, capacity]), steps=np.concatenate([steps, steps]),
        gate_xy=np.concatenate([mid, mid]), width_m=np.concatenate([width, width]),
        border_m=np.concatenate([border, border]),
        exit_region=np.array(exit_region), exit_capacity=np.array(exit_capacity), exit_steps=np.array(exit_steps),
    )


@dataclass(frozen=True)
class Flow:
    """One group routed by CCRP.

    Attributes:
        source: region the group starts in.
        exit: exit it leaves by.
        people: group size (may be fractional).
        arrival_s: when it is out.
        links: the network links it takes from its source region to the exit's region, in order.
    """

    source: int
    exit: int
    people: float
    arrival_s: float
    links: tuple[int, ...] = ()


@dataclass(frozen=True)
class Closed:
    """What hazards take out of the network.

    Attributes:
        exits: (E,) True for closed exits.
        regions: (K,) True for regions that are mostly a closed area (nothing enters them).
    """

    exits: np.ndarray
    regions: np.ndarray


def closed_parts(net: FloorNetwork, closed_exits: np.ndarray, node_xy: np.ndarray, blocked: np.ndarray) -> Closed:
    """The network's share of a closure: closed exits, and regions with most of their nodes blocked.

    Arguments:
        net: the floor network.
        closed_exits: (E,) True for closed exits.
        node_xy: (n, 2) world position of every node of the grid the closure was compiled on.
        blocked: (n,) True for the nodes in closed areas.
    """
    region = net.region_of(node_xy)
    inside = region >= 0
    nodes = np.bincount(region[inside], minlength=net.regions)
    closed = np.bincount(region[inside], blocked[inside].astype(float), minlength=net.regions)
    return Closed(exits=np.asarray(closed_exits, dtype=bool), regions=closed > 0.5 * np.maximum(nodes, 1))


def _links_by_region(net: FloorNetwork, closed: Closed | None) -> list[list[int]]:
    """Outgoing link indices of every region that are open; exits are links ``L + e`` into the sink."""
    out: list[list[int]] = [[] for _ in range(net.regions)]
    for link, (region, into) in enumerate(zip(net.src, net.dst)):
        if closed is None or not closed.regions[into]:
            out[region].append(link)
    for index, region in enumerate(net.exit_region):
        if closed is None or not closed.exits[index]:
            out[region].append(len(net.src) + index)
    return out


@numba.njit(cache=True, nogil=True)
def _first_free(skip: np.ndarray, link: int, t: int) -> int:
    """The first step >= t at which ``link`` has capacity left (``skip[t, link]`` points past full
    steps; the jumps taken are compressed)."""
    free = t
    while skip[free, link] != free:
        free = skip[free, link]
    while skip[t, link] != free:
        ahead = skip[t, link]
        skip[t, link] = free
        t = ahead
    return free


@numba.njit(cache=True, nogil=True)
def _ccrp_kernel(ptr, out_links, head, tail, steps, capacity, supply, sink, horizon):
    """CCRP on the region network: (source, link into the sink, amount, arrival step) per group, the
    groups' links (flat, sink end first, ``path_end`` closing each group's), and whether ``horizon`` steps
    sufficed (if not, the caller retries with more).

    ``ptr``/``out_links`` list each region's open outgoing links (CSR); links into the sink have
    ``head == sink``. Each search is a multi-source Dijkstra on whole steps with a bucket queue.
    """
    links = len(capacity)
    used = np.zeros((horizon + 1, links))  # time-major: a search touches the links of one step together
    skip = np.empty((horizon + 1, links), dtype=np.int64)
    for t in range(horizon + 1):
        skip[t, :] = t
    bucket = np.full(horizon + 1, -1, dtype=np.int64)
    left = supply.copy()
    never = np.iinfo(np.int64).max
    arrival = np.empty(sink + 1, dtype=np.int64)
    via_link = np.empty(sink + 1, dtype=np.int64)
    via_depart = np.empty(sink + 1, dtype=np.int64)
    done = np.zeros(sink + 1, dtype=np.bool_)
    entry_node = np.empty(len(out_links) + sink + 1, dtype=np.int64)
    entry_next = np.empty(len(out_links) + sink + 1, dtype=np.int64)
    out_source, out_link, out_amount, out_arrival = [0], [0], [0.0], [0]
    out_source.pop(); out_link.pop(); out_amount.pop(); out_arrival.pop()
    path, path_end = [0], [0]
    path.pop(); path_end.pop()
    remaining = left.sum()
    while remaining > 1e-6:
        arrival[:] = never
        via_link[:] = -1
        done[:] = False
        entries, latest = 0, 0
        for region in range(sink - 1, -1, -1):
            if left[region] > 1e-6:
                arrival[region] = 0
                entry_node[entries], entry_next[entries] = region, bucket[0]
                bucket[0] = entries
                entries += 1
        t = 0
        while t <= latest and not done[sink]:
            while bucket[t] >= 0 and not done[sink]:
                entry = bucket[t]
                bucket[t] = entry_next[entry]
                u = entry_node[entry]
                if done[u] or arrival[u] != t:
                    continue
                done[u] = True
                if u == sink:
                    break
                for k in range(ptr[u], ptr[u + 1]):
                    link = out_links[k]
                    depart = _first_free(skip, link, t)
                    reach, v = depart + steps[link], head[link]
                    if reach >= horizon:
                        return out_source, out_link, out_amount, out_arrival, path, path_end, False
                    if reach < arrival[v]:
                        arrival[v] = reach
                        via_link[v] = link
                        via_depart[v] = depart
                        entry_node[entries], entry_next[entries] = v, bucket[reach]
                        bucket[reach] = entries
                        entries += 1
                        latest = max(latest, reach)
            t += 1
        bucket[:latest + 1] = -1
        if not done[sink]:  # the rest cannot get out on open links (walled in by closed areas)
            break
        amount, node = np.inf, sink
        while via_link[node] >= 0:
            link = via_link[node]
            amount = min(amount, capacity[link] - used[via_depart[node], link])
            node = tail[link]
        amount = min(amount, left[node])
        source, node = node, sink
        exit_link = via_link[sink]
        while via_link[node] >= 0:
            link, depart = via_link[node], via_depart[node]
            path.append(link)
            used[depart, link] += amount
            if used[depart, link] >= capacity[link] - 1e-9:
                skip[depart, link] = depart + 1
            node = tail[link]
        left[source] -= amount
        remaining -= amount
        out_source.append(source); out_link.append(exit_link)
        out_amount.append(amount); out_arrival.append(arrival[sink])
        path_end.append(len(path))
    return out_source, out_link, out_amount, out_arrival, path, path_end, True


def ccrp(net: FloorNetwork, supply: np.ndarray, *, closed: Closed | None = None) -> list[Flow]:
    """Capacity-constrained route planning: repeatedly the earliest-arriving path, reserved over time
    (compiled).

    Arguments:
        net: the floor network.
        supply: (K,) people waiting in each region at t = 0.
        closed: links that hazards close, or None.
    Returns:
        The routed groups, in routing order.
    """
    links = len(net.src)
    head = np.concatenate([net.dst, np.full(len(net.exit_region), net.regions)]).astype(np.int64)
    tail = np.concatenate([net.src, net.exit_region]).astype(np.int64)
    steps = np.concatenate([net.steps, net.exit_steps]).astype(np.int64)
    capacity = np.concatenate([net.capacity, net.exit_capacity]).astype(float)
    out = _links_by_region(net, closed)
    ptr = np.concatenate([[0], np.cumsum([len(o) for o in out])]).astype(np.int64)
    out_links = np.array([link for o in out for link in o], dtype=np.int64)
    horizon = 256
    while True:
        sources, exit_links, amounts, arrivals, path, path_end, complete = _ccrp_kernel(
            ptr, out_links, head, tail, steps, capacity, np.asarray(supply, dtype=float), net.regions, horizon)
        if complete:
            break
        horizon *= 4
    starts = [0, *path_end[:-1]]
    return [Flow(source=int(s), exit=int(e) - links, people=float(a), arrival_s=float(t) * STEP_S,
                 links=tuple(int(k) for k in reversed(path[b + 1:f])))  # path[b] is the link into the sink
            for s, e, a, t, b, f in zip(sources, exit_links, amounts, arrivals, starts, path_end)]


def free_flow_s(net: FloorNetwork) -> np.ndarray:
    """(K,) quickest walk from each region's centre out of the building when nothing queues."""
    sink = net.regions
    rows = np.concatenate([net.dst, np.full(len(net.exit_region), sink)])  # links reversed, towards the sink
    cols = np.concatenate([net.src, net.exit_region])
    steps = np.concatenate([net.steps, net.exit_steps]).astype(float) * STEP_S
    graph = sparse.coo_matrix((steps, (rows, cols)), shape=(sink + 1, sink + 1)).tocsr()
    return dijkstra(graph, directed=True, indices=sink, min_only=True)[:sink]
