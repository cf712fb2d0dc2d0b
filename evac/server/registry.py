"""The master's record of connected devices: identity, token, last pose and its source, expiry."""

from __future__ import annotations

import enum
import secrets
import time
from dataclasses import dataclass, field
from itertools import count

from evac.core.conventions import Convention
from evac.localize.alignment import DeviceFrameAlignment
from evac.server.errors import Unauthorized
from evac.server.routetable import RoutePlan
from evac.server.poses import Pose


class PoseSource(enum.Enum):
    """Where a client's latest position came from."""

    NONE = "none"
    FRAME = "frame"
    POSE = "pose"


@dataclass
class Client:
    """One registered device.

    Attributes:
        id: public identifier.
        name: label given at registration.
        token: bearer secret.
        worker: localization worker its frames go to (keeps trackers on one process); -1 until its first frame.
        last_seen: monotonic time of the last report (any kind).
        pose: latest camera-to-floorplan pose, None before the first.
        frame_ts: device timestamp of that pose.
        source: where the pose came from.
        localized_at: monotonic time of the last frame that localized.
        route: the latest route sent to it (None before the first).
        route_changes: times the assigned exit changed.
        alignment: device-frame to floorplan transform, fed by localized frames with device poses.
        aligned_at: monotonic time the alignment was last fed.
        fitted_at: monotonic time of its latest fit (None before the first).
        convention: the pose convention of the device poses its frames carried.
    """

    id: str
    name: str
    token: str
    worker: int = -1
    last_seen: float = field(default_factory=time.monotonic)
    pose: Pose | None = None
    frame_ts: float | None = None
    source: PoseSource = PoseSource.NONE
    localized_at: float | None = None
    route: RoutePlan | None = None
    route_changes: int = 0
    alignment: DeviceFrameAlignment = field(default_factory=DeviceFrameAlignment)
    aligned_at: float = float("-inf")
    fitted_at: float | None = None
    convention: Convention = Convention.OPENCV

    def update_pose(self, pose: Pose, *, frame_ts: float, source: PoseSource) -> None:
        """Record a new position (from a localized frame or a pose report)."""
        self.pose, self.frame_ts, self.source = pose, frame_ts, source
        if source is PoseSource.FRAME:
            self.localized_at = time.monotonic()

    def alignment_due(self, interval_s: float) -> bool:
        """Whether a localized frame should feed the alignment now (at most once per ``interval_s``); marks it fed."""
        now = time.monotonic()
        if now - self.aligned_at < interval_s:
            return False
        self.aligned_at = now
        return True

    def assign_route(self, route: RoutePlan) -> None:
        """Record the latest route, counting changes of exit."""
        if self.route is not None and route.exit_index != self.route.exit_index:
            self.route_changes += 1
        self.route = route


@dataclass
class Registry:
    """All registered clients, found by token; clients that send frames are spread over ``workers``."""

    workers: int = 1
    clients: dict[str, Client] = field(default_factory=dict)
    by_token: dict[str, Client] = field(default_factory=dict)
    serial: count = field(default_factory=count)

    def register(self, name: str | None = None) -> Client:
        """A new client with a fresh id and token."""
        number = next(self.serial)
        client = Client(id=f"c{number}-{secrets.token_hex(3)}", name=name or f"device {number}",
                        token=secrets.token_urlsafe(24))
        self.clients[client.id] = client
        self.by_token[client.token] = client
        return client

    def authenticate(self, authorization: str | None) -> Client:
        """The client owning an ``Authorization: Bearer <token>`` header value; Unauthorized otherwise."""
        scheme, _, token = (authorization or "").partition(" ")
        if scheme.lower() != "bearer" or not token:
            raise Unauthorized("missing bearer token: send 'Authorization: Bearer <token>' from POST /v1/clients")
        client = self.by_token.get(token.strip())
        if client is None:
            raise Unauthorized("unknown or expired token: register again with POST /v1/clients")
        client.last_seen = time.monotonic()
        return client

    def worker_of(self, client: Client) -> int:
        """The client's localization worker, chosen at its first frame: the one with fewest frame clients."""
        if client.worker < 0:
            load = [0] * max(self.workers, 1)
            for other in self.clients.values():
                if other.worker >= 0:
                    load[other.worker] += 1
            client.worker = load.index(min(load))
        return client.worker

    def expire(self, *, ttl_s: float) -> list[Client]:
        """Remove and return the clients that have not reported for ``ttl_s`` seconds."""
        cutoff = time.monotonic() - ttl_s
        gone = [c for c in self.clients.values() if c.last_seen < cutoff]
        for client in gone:
            del self.clients[client.id]
            del self.by_token[client.token]
        return gone
