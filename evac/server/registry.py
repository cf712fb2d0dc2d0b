"""The master's record of devices: the enrolled ones (persistent, :mod:`evac.server.state`) and the live ones
(last pose and its source, route, expiry from the density map after silence)."""

from __future__ import annotations

import enum
import secrets
import time
from dataclasses import dataclass, field
from itertools import count

from evac.core.conventions import Convention
from evac.localize.alignment import DeviceFrameAlignment
from evac.server.auth import bearer_secret, token_digest
from evac.server.errors import Unauthorized
from evac.server.routetable import RoutePlan
from evac.server.poses import Pose
from evac.server.state import DeviceRecord, DeviceStore

TOKEN_TTL_S = 24 * 3600.0
"""Lifetime (s) of a device token from enrolment: a working day and the night after (``evac serve --token-ttl``)."""


class PoseSource(enum.Enum):
    """Where a client's latest position came from."""

    NONE = "none"
    FRAME = "frame"
    POSE = "pose"


@dataclass
class Client:
    """One live device (enrolled, and reporting).

    Attributes:
        id: public identifier.
        name: label given at registration.
        token_sha256: digest of its bearer token.
        expires_at: wall-clock time (Unix s) its token stops authenticating.
        worker: localization worker its frames go to (keeps trackers on one process); -1 until its first frame.
        last_seen: monotonic time of the last report (any kind).
        pose: latest camera-to-floorplan pose, None before the first.
        frame_ts: device timestamp of that pose.
        source: where the pose came from.
        localized_at: monotonic time of the last frame that localized.
        route: the latest route sent to it (None before the first).
        route_changes: times the assigned exit changed.
        left_by: the exit its latest position stands in (it is out of the building), -1 while inside.
        alignment: device-frame to floorplan transform, fed by localized frames with device poses.
        aligned_at: monotonic time the alignment was last fed.
        fitted_at: monotonic time of its latest fit (None before the first).
        convention: the pose convention of the device poses its frames carried.
    """

    id: str
    name: str
    token_sha256: str
    expires_at: float
    worker: int = -1
    last_seen: float = field(default_factory=time.monotonic)
    pose: Pose | None = None
    frame_ts: float | None = None
    source: PoseSource = PoseSource.NONE
    localized_at: float | None = None
    route: RoutePlan | None = None
    route_changes: int = 0
    left_by: int = -1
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
    """Enrolled devices (in ``store``) and the live ones, found by token digest; clients that send frames are
    spread over ``workers``. A device that fell silent leaves the live set (and the density map) but its token
    keeps working until it expires, as it does across a restart with the same store."""

    workers: int = 1
    store: DeviceStore = field(default_factory=DeviceStore)
    token_ttl_s: float = TOKEN_TTL_S
    clients: dict[str, Client] = field(default_factory=dict)
    by_token: dict[str, Client] = field(default_factory=dict)
    serial: count = field(default_factory=count)

    def register(self, name: str | None = None) -> tuple[Client, str]:
        """Enrol a new device with a fresh id and token: (live client, its bearer token)."""
        number = next(self.serial)
        token = secrets.token_urlsafe(24)
        client = Client(id=f"c{number}-{secrets.token_hex(4)}", name=name or f"device {number}",
                        token_sha256=token_digest(token), expires_at=time.time() + self.token_ttl_s)
        self.store.add(id=client.id, name=client.name, token_sha256=client.token_sha256, expires_at=client.expires_at)
        self._go_live(client)
        return client, token

    def authenticate(self, authorization: str | None) -> Client:
        """The device owning an ``Authorization: Bearer <token>`` header value (live again if it was silent or
        enrolled before a restart); Unauthorized otherwise."""
        client = self.device_of(bearer_secret(authorization))
        if client is None:
            raise Unauthorized("unknown or expired device token: enrol again with POST /v1/clients")
        client.last_seen = time.monotonic()
        return client

    def touch(self, client: Client) -> None:
        """A report from a connected client (the stream): seen now, live again if it fell silent; Unauthorized
        once its token has expired."""
        if client.expires_at <= time.time():
            if client.id in self.clients:
                self._drop(client)
            raise Unauthorized("this device token expired: enrol again with POST /v1/clients")
        client.last_seen = time.monotonic()
        if client.id not in self.clients:
            self._go_live(client)

    def device_of(self, token: str) -> Client | None:
        """The live client of a device token, brought back from the store when it is not live; None when unknown."""
        digest = token_digest(token)
        client = self.by_token.get(digest)
        if client is not None and client.expires_at <= time.time():
            self._drop(client)
            client = None
        if client is None:
            record = self.store.find(digest)
            if record is None:
                return None
            client = self._go_live(self._revive(record))
        return client

    @staticmethod
    def _revive(record: DeviceRecord) -> Client:
        alignment = DeviceFrameAlignment.from_pairs(record.device_poses, record.floor_poses)
        fitted = None if record.fitted_at is None or alignment.fit is None else \
            time.monotonic() - (time.time() - record.fitted_at)
        return Client(id=record.id, name=record.name, token_sha256=record.token_sha256, expires_at=record.expires_at,
                      alignment=alignment, fitted_at=fitted, convention=Convention.named(record.convention))

    def _go_live(self, client: Client) -> Client:
        self.clients[client.id] = client
        self.by_token[client.token_sha256] = client
        return client

    def _drop(self, client: Client) -> None:
        del self.clients[client.id]
        del self.by_token[client.token_sha256]

    def save_alignment(self, client: Client) -> None:
        """Persist a client's alignment (pose pairs, convention, time of the latest fit)."""
        fitted = None if client.fitted_at is None else time.time() - (time.monotonic() - client.fitted_at)
        self.store.save_alignment(client.id, *client.alignment.pairs(), convention=client.convention.value,
                                  fitted_at=fitted)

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
        """Remove from the live set and return the clients that have not reported for ``ttl_s`` seconds."""
        cutoff = time.monotonic() - ttl_s
        gone = [c for c in self.clients.values() if c.last_seen < cutoff or c.expires_at <= time.time()]
        for client in gone:
            self._drop(client)
        return gone
