"""Exit hysteresis: keep a user's current exit unless another is better by a margin.

As the paper's discussion proposes against back-and-forth switching when the
density map changes a little. Costs to every exit come from one field per exit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evac.routing.field import exit_fields
from evac.routing.grid import BETA, GridGraph
from evac.routing.plans import Plans


@dataclass
class ExitHysteresis:
    """Remembers each client's exit and switches only for a clear gain.

    Attributes:
        margin: relative gain needed to switch: the best exit must cost less than
            ``(1 - margin)`` times the current exit's cost.
    """

    margin: float = 0.1
    current: dict[str, int] = field(default_factory=dict)

    def choose(self, client_id: str, exit_costs: np.ndarray) -> int:
        """The exit for a client given its cost to every exit (inf where unreachable); -1 if none."""
        costs = np.asarray(exit_costs, dtype=float)
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]):
            self.current.pop(client_id, None)
            return -1
        kept = self.current.get(client_id)
        if kept is not None and np.isfinite(costs[kept]) and costs[best] >= (1.0 - self.margin) * costs[kept]:
            return kept
        self.current[client_id] = best
        return best

    def forget(self, client_id: str) -> None:
        """Drop a client's remembered exit."""
        self.current.pop(client_id, None)


def sticky_plans(graph: GridGraph, client_ids: list[str], starts: np.ndarray,
                 density: np.ndarray | None, hysteresis: ExitHysteresis, *, beta: float = BETA) -> Plans:
    """Routes of clients at ``starts`` (valid nodes), each to the exit ``hysteresis`` picks."""
    fields = exit_fields(graph, density, beta=beta)
    starts = np.asarray(starts, dtype=np.int64)
    per_exit = np.stack([f.cost[starts] for f in fields], axis=1)
    chosen = np.array([hysteresis.choose(c, per_exit[i]) for i, c in enumerate(client_ids)], dtype=int)
    reachable = chosen >= 0
    followed = [(idx, *fields[k].follow(starts[idx]))
                for k in range(len(fields)) if len(idx := np.flatnonzero(chosen == k))]
    width = max([w.shape[1] for _, w, _ in followed], default=1)
    walk = np.repeat(starts[:, None], width, axis=1)
    length = np.zeros(len(starts), dtype=np.int64)
    for idx, w, l in followed:
        walk[idx, : w.shape[1]] = w
        walk[idx, w.shape[1]:] = w[:, -1:]
        length[idx] = l
    cost = np.where(reachable, per_exit[np.arange(len(starts)), np.maximum(chosen, 0)], np.inf)
    return Plans(cost=cost, exit_index=chosen, walk=walk, length=length)
