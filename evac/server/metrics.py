"""Prometheus text-format metrics: request counters, latency histograms, frame rate, localized fraction."""

from __future__ import annotations

import asyncio
import bisect
import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

LAG_PROBE_S = 0.05
"""Period of the event-loop lag probes (server and replay)."""
LATENCY_BUCKETS_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2)
RATE_WINDOW_S = 10.0


@dataclass
class Histogram:
    """Cumulative-bucket histogram of one labelled series."""

    counts: list[int] = field(default_factory=lambda: [0] * (len(LATENCY_BUCKETS_S) + 1))
    total: float = 0.0

    def observe(self, value: float) -> None:
        """Count one observation (plain Python: this runs per message)."""
        self.counts[bisect.bisect_left(LATENCY_BUCKETS_S, value)] += 1
        self.total += value

    def lines(self, name: str, labels: str) -> list[str]:
        """Text-format lines ``_bucket``, ``_sum``, ``_count``."""
        cumulative = np.cumsum(self.counts)
        bounds = [f"{b:g}" for b in LATENCY_BUCKETS_S] + ["+Inf"]
        out = [f'{name}_bucket{{{labels},le="{b}"}} {c}' for b, c in zip(bounds, cumulative)]
        out.append(f"{name}_sum{{{labels}}} {self.total:.6f}")
        out.append(f"{name}_count{{{labels}}} {cumulative[-1]}")
        return out


@dataclass
class Metrics:
    """Everything ``GET /metrics`` reports, updated by the request handlers."""

    latency: dict[str, Histogram] = field(default_factory=dict)
    localization: Histogram = field(default_factory=Histogram)
    loop_lag: Histogram = field(default_factory=Histogram)
    replies: dict[tuple[str, int], int] = field(default_factory=dict)
    frames: int = 0
    frames_localized: int = 0
    frames_dropped: int = 0
    recent_frames: deque = field(default_factory=deque)

    def observe_request(self, kind: str, seconds: float, status: int) -> None:
        """One answered request of ``kind`` (frame, pose, route, ...) with its status and latency."""
        self.latency.setdefault(kind, Histogram()).observe(seconds)
        self.replies[(kind, status)] = self.replies.get((kind, status), 0) + 1

    def observe_frame(self, *, localized: bool, worker_seconds: float) -> None:
        """One frame a worker processed."""
        self.frames += 1
        self.frames_localized += int(localized)
        self.localization.observe(worker_seconds)
        now = time.monotonic()
        self.recent_frames.append(now)
        while self.recent_frames and self.recent_frames[0] < now - RATE_WINDOW_S:
            self.recent_frames.popleft()

    def frames_per_second(self) -> float:
        """Frames processed per second over the last ``RATE_WINDOW_S``."""
        now = time.monotonic()
        return sum(1 for t in self.recent_frames if t >= now - RATE_WINDOW_S) / RATE_WINDOW_S

    def localized_fraction(self) -> float:
        """Fraction of processed frames that were localized (0 before the first frame)."""
        return self.frames_localized / self.frames if self.frames else 0.0

    def render(self, *, gauges: dict[str, float], queue_depths: list[int]) -> str:
        """The Prometheus text exposition.

        Arguments:
            gauges: extra ``evac_<name>`` gauges (clients, field age, ...).
            queue_depths: frames waiting or running per localization worker.
        """
        out = ["# TYPE evac_request_latency_seconds histogram"]
        for kind, histogram in sorted(self.latency.items()):
            out += histogram.lines("evac_request_latency_seconds", f'kind="{kind}"')
        out += ["# TYPE evac_localization_seconds histogram",
                *self.localization.lines("evac_localization_seconds", 'stage="worker"'),
                "# TYPE evac_loop_lag_seconds histogram",
                *self.loop_lag.lines("evac_loop_lag_seconds", 'probe="sleep"')]
        out.append("# TYPE evac_replies_total counter")
        out += [f'evac_replies_total{{kind="{k}",status="{s}"}} {n}' for (k, s), n in sorted(self.replies.items())]
        out += ["# TYPE evac_frames_total counter", f"evac_frames_total {self.frames}",
                "# TYPE evac_frames_localized_total counter", f"evac_frames_localized_total {self.frames_localized}",
                "# TYPE evac_frames_dropped_total counter", f"evac_frames_dropped_total {self.frames_dropped}",
                "# TYPE evac_frames_per_second gauge", f"evac_frames_per_second {self.frames_per_second():.3f}",
                "# TYPE evac_localized_fraction gauge", f"evac_localized_fraction {self.localized_fraction():.4f}",
                "# TYPE evac_queue_depth gauge"]
        out += [f'evac_queue_depth{{worker="{i}"}} {d}' for i, d in enumerate(queue_depths)]
        for name, value in sorted(gauges.items()):
            out += [f"# TYPE evac_{name} gauge", f"evac_{name} {value:g}"]
        return "\n".join(out) + "\n"


async def probe_loop_lag(record: Callable[[float], None], *, period_s: float = LAG_PROBE_S) -> None:
    """Until cancelled, every ``period_s``: ``record`` how many seconds late this event loop woke up
    (a message that arrives meanwhile waits as long)."""
    while True:
        asked = time.perf_counter()
        await asyncio.sleep(period_s)
        record(max(0.0, time.perf_counter() - asked - period_s))


def rss_bytes(pid: int | str = "self") -> int:
    """Resident memory of a process (Linux ``/proc``; 0 when it is gone)."""
    try:
        with open(f"/proc/{pid}/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, IndexError, ValueError):
        return 0


def server_rss_bytes() -> int:
    """Resident memory of this process plus its worker processes."""
    return rss_bytes() + sum(rss_bytes(child.pid) for child in multiprocessing.active_children())
