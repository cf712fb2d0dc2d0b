"""Compiled graph searches (numba): best-first search to a set of goals, the reverse field, walks.

All searches use the step cost of :mod:`routing.grid`: entering node ``v`` over an
edge of length ``l`` metres costs ``max(beta * l + node_cost[v], MIN_STEP_COST)``,
with ``node_cost`` from :meth:`GridGraph.node_costs`. The open list is a binary
heap with lazy deletion; the closed set and g-values are per-node tables stamped
with a search id (node ids are a perfect hash, so no table needs clearing between
searches) — the heap plus hash table of the paper's Algorithm 1.
"""

from __future__ import annotations

import numba
import numpy as np

from evac.routing.grid import MIN_STEP_COST


@numba.njit(cache=True, inline="always")
def _put(keys: np.ndarray, vals: np.ndarray, i: int, key: float, val: int) -> None:
    """Store (key, val) at heap slot ``i``."""
    keys[i] = key
    vals[i] = val


@numba.njit(cache=True, inline="always")
def _heap_push(keys: np.ndarray, vals: np.ndarray, size: int, key: float, val: int) -> int:
    """Push (key, val) onto the binary min-heap held in ``keys[:size]``; returns the new size."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= key:
            break
        _put(keys, vals, i, keys[parent], vals[parent])
        i = parent
    _put(keys, vals, i, key, val)
    return size + 1


@numba.njit(cache=True, inline="always")
def _heap_pop(keys: np.ndarray, vals: np.ndarray, size: int) -> tuple[float, int, int]:
    """Pop the smallest (key, val); returns ``(key, val, new_size)``."""
    top_key, top_val = keys[0], vals[0]
    size -= 1
    key, val = keys[size], vals[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        _put(keys, vals, i, keys[child], vals[child])
        i = child
    _put(keys, vals, i, key, val)
    return top_key, top_val, size


@numba.njit(cache=True, inline="always")
def _step(length_m: float, beta: float, node_cost: float) -> float:
    """Cost of one move."""
    return max(beta * length_m + node_cost, MIN_STEP_COST)


@numba.njit(cache=True, nogil=True)
def _best_first(ptr, other, length_m, node_cost, beta, start, goal, heuristic,
                g, g_stamp, closed_stamp, pred, search_id, heap_keys, heap_vals):
    """A* (Dijkstra when ``heuristic`` is 0) from ``start`` until the first goal node is closed.

    Returns ``(cost, goal_node)``, ``(inf, -1)`` if no goal is reachable; ``pred``
    holds the predecessors of the closed nodes.
    """
    g[start] = 0.0
    g_stamp[start] = search_id
    pred[start] = -1
    size = _heap_push(heap_keys, heap_vals, 0, heuristic[start], start)
    while size > 0:
        _, u, size = _heap_pop(heap_keys, heap_vals, size)
        if closed_stamp[u] == search_id:
            continue
        closed_stamp[u] = search_id
        if goal[u]:
            return g[u], u
        for e in range(ptr[u], ptr[u + 1]):
            v = other[e]
            if closed_stamp[v] == search_id:
                continue
            cost = g[u] + _step(length_m[e], beta, node_cost[v])
            if g_stamp[v] != search_id or cost < g[v]:
                g[v] = cost
                g_stamp[v] = search_id
                pred[v] = u
                size = _heap_push(heap_keys, heap_vals, size, cost + heuristic[v], v)
    return np.inf, -1


@numba.njit(cache=True, nogil=True)
def plan_each(ptr, other, length_m, node_cost, beta, starts, goals, heuristics):
    """Plan every start on its own: one best-first search per (start, goal set); keep the cheapest.

    Arguments:
        ptr, other, length_m: the forward CSR of the graph.
        node_cost: (n,) density part of the cost of entering each node.
        beta: distance weight.
        starts: (N,) start nodes.
        goals: (K, n) bool, K goal sets (all exits at once, or one per exit).
        heuristics: (K, n) admissible cost-to-goal estimates for each goal set.

    Returns:
        ``(cost (N,), goal_node (N,), flat, offsets)``: the path of start ``i`` is
        ``flat[offsets[i]:offsets[i + 1]]`` from start to goal (empty if unreachable).
    """
    n = len(node_cost)
    sets = goals.shape[0]
    g = np.empty(n)
    g_stamp = np.full(n, -1, dtype=np.int64)
    closed_stamp = np.full(n, -1, dtype=np.int64)
    pred = np.empty((sets, n), dtype=np.int64)
    heap_keys = np.empty(len(other) + 1)
    heap_vals = np.empty(len(other) + 1, dtype=np.int64)
    cost = np.full(len(starts), np.inf)
    goal_node = np.full(len(starts), -1, dtype=np.int64)
    offsets = np.zeros(len(starts) + 1, dtype=np.int64)
    flat = np.empty(max(16 * len(starts), 16), dtype=np.int64)
    search_id = 0
    for i in range(len(starts)):
        best_set = -1
        for k in range(sets):
            c, reached = _best_first(ptr, other, length_m, node_cost, beta, starts[i], goals[k],
                                     heuristics[k], g, g_stamp, closed_stamp, pred[k], search_id,
                                     heap_keys, heap_vals)
            search_id += 1
            if reached >= 0 and c < cost[i]:
                cost[i], goal_node[i], best_set = c, reached, k
        steps = 0
        if best_set >= 0:
            v = goal_node[i]
            while v >= 0:
                steps += 1
                v = pred[best_set, v]
        if offsets[i] + steps > len(flat):
            grown = np.empty(max(2 * len(flat), offsets[i] + steps), dtype=np.int64)
            grown[: offsets[i]] = flat[: offsets[i]]
            flat = grown
        v = goal_node[i]
        for s in range(steps):
            flat[offsets[i] + steps - 1 - s] = v
            v = pred[best_set, v]
        offsets[i + 1] = offsets[i] + steps
    return cost, goal_node, flat, offsets


@numba.njit(cache=True, nogil=True)
def reverse_field(ptr, other, length_m, node_cost, beta, sources):
    """Multi-source Dijkstra backwards from ``sources`` (exit nodes) over the in-edges CSR.

    Returns:
        ``(cost, next_node, source)``: optimal cost-to-go of each node, the next node
        on its optimal path (-1 at sources and where unreachable) and the source reached.
    """
    n = len(node_cost)
    cost = np.full(n, np.inf)
    next_node = np.full(n, -1, dtype=np.int64)
    source = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    heap_keys = np.empty(len(other) + len(sources) + 1)
    heap_vals = np.empty(len(other) + len(sources) + 1, dtype=np.int64)
    size = 0
    for s in sources:
        cost[s] = 0.0
        source[s] = s
        size = _heap_push(heap_keys, heap_vals, size, 0.0, s)
    while size > 0:
        _, u, size = _heap_pop(heap_keys, heap_vals, size)
        if closed[u]:
            continue
        closed[u] = True
        for e in range(ptr[u], ptr[u + 1]):
            v = other[e]  # the edge is v -> u: entering u
            if closed[v]:
                continue
            c = cost[u] + _step(length_m[e], beta, node_cost[u])
            if c < cost[v]:
                cost[v] = c
                next_node[v] = u
                source[v] = source[u]
                size = _heap_push(heap_keys, heap_vals, size, c, v)
    return cost, next_node, source


@numba.njit(cache=True, nogil=True)
def follow_all(next_node, starts):
    """Walk ``next_node`` from every start; returns ``(walk (N, L) padded with the last node, length)``."""
    length = np.ones(len(starts), dtype=np.int64)
    for i in range(len(starts)):
        v = starts[i]
        while next_node[v] >= 0:
            v = next_node[v]
            length[i] += 1
    walk = np.empty((len(starts), max(length.max() if len(starts) else 1, 1)), dtype=np.int64)
    for i in range(len(starts)):
        v = starts[i]
        for s in range(walk.shape[1]):
            walk[i, s] = v
            if next_node[v] >= 0:
                v = next_node[v]
    return walk, length
