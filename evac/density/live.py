"""The live density map: devices report positions, old reports fade out and expire."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from evac.density.grid import kernel_for, node_density
from evac.density.kernel import GAMMA
from evac.floorplan.model import Floorplan


@dataclass(frozen=True)
class Report:
    """The last position a client reported.

    Attributes:
        xy: world (x, y) metres.
        t: time of the report, seconds (any clock, as long as it is the same for all calls).
    """

    xy: tuple[float, float]
    t: float


class DensityMap:
    """Density of the people whose devices report their positions.

    A report counts fully for ``hold_s`` seconds, then its weight falls linearly
    to zero at ``max_age_s``, after which it is dropped. ``version`` increases
    whenever the set of reports changes, so a router can tell when to recompute.
    Thread-safe.

    Arguments:
        plan: the floorplan.
        gamma: the paper's gain.
        radius_m: half-width of the kernel patch, metres.
        max_age_s: age at which a report expires.
        hold_s: age until which a report counts fully (default: half of ``max_age_s``).
    """

    def __init__(self, plan: Floorplan, *, gamma: float = GAMMA, radius_m: float = 2.0,
                 max_age_s: float = 5.0, hold_s: float | None = None):
        if max_age_s <= 0:
            raise ValueError("max_age_s must be positive")
        self.plan = plan
        self.kernel = kernel_for(plan, gamma=gamma, radius_m=radius_m)
        self.max_age_s = float(max_age_s)
        self.hold_s = min(float(max_age_s / 2 if hold_s is None else hold_s), self.max_age_s)
        self.version = 0
        self._reports: dict[str, Report] = {}
        self._latest_t = float("-inf")
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._reports)

    def report(self, client_id: str, xy: tuple[float, float] | np.ndarray, t: float) -> None:
        """Record a client's position at time ``t`` (replacing its previous report)."""
        with self._lock:
            self._reports[str(client_id)] = Report(xy=(float(xy[0]), float(xy[1])), t=float(t))
            self._latest_t = max(self._latest_t, float(t))
            self.version += 1

    def remove(self, client_id: str) -> None:
        """Forget a client (e.g. it has left the building); unknown ids are ignored."""
        with self._lock:
            if self._reports.pop(str(client_id), None) is not None:
                self.version += 1

    def weights(self, t: float | None = None) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Expire old reports and return ``(client_ids, positions (N, 2), weights (N,))`` at ``t``."""
        with self._lock:
            now = self._latest_t if t is None else float(t)
            expired = [cid for cid, rep in self._reports.items() if now - rep.t > self.max_age_s]
            for cid in expired:
                del self._reports[cid]
            if expired:
                self.version += 1
            ids = list(self._reports)
            xy = np.array([self._reports[c].xy for c in ids], dtype=float).reshape(-1, 2)
            age = now - np.array([self._reports[c].t for c in ids], dtype=float)
        fade = max(self.max_age_s - self.hold_s, 1e-12)
        weight = np.clip((self.max_age_s - age) / fade, 0.0, 1.0)
        return ids, xy, weight

    def node_density(self, t: float | None = None) -> np.ndarray:
        """Density per free-cell node at time ``t`` (default: the latest report's time)."""
        _, xy, weight = self.weights(t)
        return node_density(self.kernel, xy, weights=weight)

    def grid(self, t: float | None = None) -> np.ndarray:
        """The (rows, cols) density grid at time ``t`` (default: the latest report's time)."""
        return self.kernel.to_grid(self.node_density(t))
