"""Client registry: tokens, worker assignment of frame clients, expiry."""

from __future__ import annotations

import time

import pytest

from evac.server.errors import Unauthorized
from evac.server.registry import Registry


def test_frame_clients_spread_over_the_workers_whatever_the_pose_clients():
    registry = Registry(workers=2)
    [registry.register(f"pose {i}") for i in range(5)]
    headsets = [registry.register(f"headset {i}") for i in range(4)]
    assert [registry.worker_of(h) for h in headsets] == [0, 1, 0, 1]
    assert registry.worker_of(headsets[0]) == 0  # kept once chosen


def test_tokens_authenticate_their_client_only():
    registry = Registry()
    client = registry.register("a")
    assert registry.authenticate(f"Bearer {client.token}") is client
    for header in (None, "", "Bearer", f"Basic {client.token}", "Bearer nope"):
        with pytest.raises(Unauthorized):
            registry.authenticate(header)


def test_silent_clients_expire_and_their_tokens_stop_working():
    registry = Registry()
    quiet, busy = registry.register("quiet"), registry.register("busy")
    quiet.last_seen -= 30
    assert registry.expire(ttl_s=10) == [quiet]
    assert list(registry.clients.values()) == [busy]
    with pytest.raises(Unauthorized):
        registry.authenticate(f"Bearer {quiet.token}")
    assert time.monotonic() - busy.last_seen < 10
