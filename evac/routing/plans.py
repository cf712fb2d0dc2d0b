"""Routes of many users as node walks: the common result of every planner."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evac.routing.field import CostField


@dataclass(frozen=True)
class Plans:
    """Optimal routes of many users, as node walks.

    Attributes:
        cost: (N,) optimal cost to the chosen exit (inf if no exit is reachable).
        exit_index: (N,) index of the exit reached (-1 if none).
        walk: (N, L) node indices from start to exit, padded with the last node.
        length: (N,) number of nodes of each walk (0 if unreachable).
    """

    cost: np.ndarray
    exit_index: np.ndarray
    walk: np.ndarray
    length: np.ndarray

    def nodes(self, i: int) -> np.ndarray:
        """The walk of user ``i`` (start to exit, unpadded)."""
        return self.walk[i, : self.length[i]]


def pad_walks(flat: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Ragged walks ``flat[offsets[i]:offsets[i+1]]`` -> (N, L) padded with each walk's last node."""
    length = np.diff(offsets)
    width = max(int(length.max(initial=0)), 1)
    index = offsets[:-1, None] + np.minimum(np.arange(width), np.maximum(length - 1, 0)[:, None])
    walk = flat[np.minimum(index, max(len(flat) - 1, 0))] if len(flat) else np.full(index.shape, -1)
    return np.where(length[:, None] > 0, walk, -1)


def concat_plans(parts: list[Plans]) -> Plans:
    """Join the plans of consecutive groups of users (e.g. from several workers)."""
    if not parts:
        return Plans(cost=np.zeros(0), exit_index=np.zeros(0, dtype=int),
                     walk=np.zeros((0, 1), dtype=np.int64), length=np.zeros(0, dtype=int))
    width = max(p.walk.shape[1] for p in parts)
    walks = [np.pad(p.walk, ((0, 0), (0, width - p.walk.shape[1])), mode="edge") if p.walk.size
             else np.zeros((0, width), dtype=np.int64) for p in parts]
    return Plans(cost=np.concatenate([p.cost for p in parts]),
                 exit_index=np.concatenate([p.exit_index for p in parts]),
                 walk=np.concatenate(walks), length=np.concatenate([p.length for p in parts]))


def plans_from_field(field: CostField, starts: np.ndarray) -> Plans:
    """Read the plans of ``starts`` (node indices) off a cost-to-go field."""
    walk, length = field.follow(starts)
    reachable = np.isfinite(field.cost[starts])
    return Plans(cost=field.cost[starts], exit_index=field.exit_index[starts], walk=walk,
                 length=np.where(reachable, length, 0))
