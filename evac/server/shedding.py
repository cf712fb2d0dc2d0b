"""Overload shedding: every API request is answered promptly, refused ones with ``Retry-After``.

An ASGI middleware in front of the ``/v1`` API (monitoring, health and the dashboard pass through):

- **per client** (by its bearer credentials; not for enrolment, whose key all devices share): a token
  bucket of ``client_hz`` requests per second (``client_burst`` deep); a client above it gets 429;
- **whole server**: when the event loop is behind by more than ``lag_limit_s`` now (the lag probe's
  timer is that overdue: the loop has been busy with other callbacks all that time), or
  ``max_inflight`` requests are already in progress, a new request gets 503 at once instead of joining
  the backlog. A past lag alone (a garbage collection, the process descheduled on a busy machine)
  refuses nothing: the loop runs timers first when it wakes up, so the probe is on time again before
  any request is judged. A refusal costs the master about 0.03 ms against about 0.6 ms for a served
  pose (estimated from two 400-client runs), so refusing drains the backlog and the requests that
  are served wait at most about ``lag_limit_s``.

Both refusals carry ``Retry-After`` (``ServerConfig.retry_after_s``) and a JSON ``detail``. WebSocket
messages are not shed here: the stream answers each message (``throttle`` for overloaded workers,
latest frame wins).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

SHED_PREFIX = "/v1/"
"""Requests under this path are subject to shedding."""
OPERATOR_READS = frozenset({"/v1/state", "/v1/density"})
"""Never refused for lag (a dashboard polls them a couple of times a second, and the operator must see the
building most when it is busiest); the in-flight limit and the per-client bucket still hold."""
SHARED_CREDENTIALS_PATHS = frozenset({"/v1/clients"})
"""Paths whose credentials many clients share (every device enrols with the one enrolment key): no per-client
bucket, only the server-wide limits."""


@dataclass(frozen=True, kw_only=True)
class SheddingConfig:
    """Limits of the load shedder.

    Attributes:
        lag_limit_s: event-loop lag (s) above which new API requests are refused with 503; the served
            requests' latency is bounded by about this plus their own handling time.
        max_inflight: API requests in progress at once before new ones are refused with 503 (frames
            waiting for a worker count; the workers' own queues refuse first).
        client_hz: sustained requests per second one client may send (4 x the 5 Hz a device reports at).
        client_burst: requests a client may send at once after a quiet spell.
        max_clients: token buckets kept; beyond, the oldest are forgotten (a flood of made-up tokens
            cannot grow the table).
        probe_s: period (s) of the event-loop lag probe.
    """

    lag_limit_s: float = 0.1
    max_inflight: int = 256
    client_hz: float = 20.0
    client_burst: float = 20.0
    max_clients: int = 100_000
    probe_s: float = 0.01


@dataclass
class Bucket:
    """A client's token bucket."""

    tokens: float
    at: float


@dataclass
class LoadShedder:
    """The shedding middleware's state (wrap the app with :meth:`middleware`; start :meth:`probe` on the loop)."""

    config: SheddingConfig = field(default_factory=SheddingConfig)
    retry_after_s: int = 1
    inflight: int = 0
    probe_due: float = float("inf")
    refused: dict[int, int] = field(default_factory=lambda: {429: 0, 503: 0})
    buckets: dict[bytes, Bucket] = field(default_factory=dict)

    def note_lag(self, lag_s: float) -> None:
        """The probe (:func:`evac.server.metrics.probe_loop_lag` every ``probe_s``) woke up ``lag_s`` late and
        sleeps again at once: its next wake-up is due in ``probe_s``."""
        self.probe_due = time.perf_counter() + self.config.probe_s

    def current_lag_s(self) -> float:
        """How far behind the loop is now: how long the probe's timer has been overdue."""
        return max(0.0, time.perf_counter() - self.probe_due)

    def verdict(self, scope: dict) -> tuple[int, str] | None:
        """(status, reason) of a refusal, None to serve the request."""
        if self.inflight >= self.config.max_inflight:
            return 503, f"the server is at its limit of {self.config.max_inflight} requests in progress"
        lag = self.current_lag_s()
        if lag > self.config.lag_limit_s and scope["path"] not in OPERATOR_READS:
            return 503, f"the server is overloaded (running {lag:.2f} s behind)"
        if scope["path"] not in SHARED_CREDENTIALS_PATHS and not self._take_token(scope):
            return 429, f"this client sends more than {self.config.client_hz:g} requests per second"
        return None

    def _take_token(self, scope: dict) -> bool:
        key = next((value for name, value in scope["headers"] if name == b"authorization"), None)
        if key is None:
            return True  # refused by authentication anyway
        now = time.monotonic()
        bucket = self.buckets.get(key)
        if bucket is None:
            if len(self.buckets) >= self.config.max_clients:
                del self.buckets[next(iter(self.buckets))]
            bucket = self.buckets[key] = Bucket(tokens=self.config.client_burst, at=now)
        bucket.tokens = min(self.config.client_burst, bucket.tokens + (now - bucket.at) * self.config.client_hz)
        bucket.at = now
        if bucket.tokens < 1.0:
            return False
        bucket.tokens -= 1.0
        return True

    def middleware(self, app):
        """The ASGI app ``app`` behind the shedder."""

        async def shed(scope, receive, send) -> None:
            if scope["type"] != "http" or not scope["path"].startswith(SHED_PREFIX):
                return await app(scope, receive, send)
            refusal = self.verdict(scope)
            if refusal is not None:
                return await self._refuse(send, *refusal)
            self.inflight += 1
            try:
                await app(scope, receive, send)
            finally:
                self.inflight -= 1

        return shed

    async def _refuse(self, send, status: int, reason: str) -> None:
        self.refused[status] += 1
        body = json.dumps({"detail": f"{reason}: retry after {self.retry_after_s} s"}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"retry-after", str(self.retry_after_s).encode())]})
        await send({"type": "http.response.body", "body": body})
