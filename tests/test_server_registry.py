"""Client registry: tokens, worker assignment of frame clients, expiry from the live set, persistence."""

from __future__ import annotations

import time

import numpy as np
import pytest

from evac.server.errors import Unauthorized
from evac.server.registry import Registry
from evac.server.state import DeviceStore


def test_frame_clients_spread_over_the_workers_whatever_the_pose_clients():
    registry = Registry(workers=2)
    [registry.register(f"pose {i}") for i in range(5)]
    headsets = [registry.register(f"headset {i}")[0] for i in range(4)]
    assert [registry.worker_of(h) for h in headsets] == [0, 1, 0, 1]
    assert registry.worker_of(headsets[0]) == 0  # kept once chosen


def test_tokens_authenticate_their_client_only():
    registry = Registry()
    client, token = registry.register("a")
    other, _ = registry.register("b")
    assert registry.authenticate(f"Bearer {token}") is client
    for header in (None, "", "Bearer", f"Basic {token}", "Bearer nope", f"Bearer {client.token_sha256}"):
        with pytest.raises(Unauthorized):
            registry.authenticate(header)


def test_silent_clients_leave_the_live_set_and_come_back_with_their_token():
    registry = Registry()
    (quiet, quiet_token), (busy, _) = registry.register("quiet"), registry.register("busy")
    quiet.last_seen -= 30
    assert registry.expire(ttl_s=10) == [quiet]
    assert list(registry.clients.values()) == [busy]
    back = registry.authenticate(f"Bearer {quiet_token}")
    assert back.id == quiet.id and back.pose is None and set(registry.clients) == {quiet.id, busy.id}
    assert time.monotonic() - busy.last_seen < 10


def test_expired_tokens_stop_working():
    registry = Registry(token_ttl_s=0.2)
    client, token = registry.register("short")
    assert registry.authenticate(f"Bearer {token}") is client
    time.sleep(0.3)
    with pytest.raises(Unauthorized, match="expired"):
        registry.authenticate(f"Bearer {token}")
    assert registry.expire(ttl_s=10) == [] and registry.clients == {}


def test_devices_and_alignments_survive_a_new_registry_on_the_same_state(tmp_path):
    registry = Registry(store=DeviceStore(tmp_path))
    client, token = registry.register("headset")
    rng = np.random.default_rng(0)
    floor = np.repeat(np.eye(4)[None], 6, axis=0)
    floor[:, :3, 3] = rng.uniform(0, 5, (6, 3))
    device = floor.copy()
    device[:, :3, 3] += [1.0, -2.0, 0.0]  # the device frame: floorplan shifted
    for d, f in zip(device, floor):
        client.alignment.add(d, f)
    registry.save_alignment(client)
    registry.store.close()
    restarted = Registry(store=DeviceStore(tmp_path))
    back = restarted.authenticate(f"Bearer {token}")
    assert (back.id, back.name) == (client.id, client.name)
    probe = np.eye(4)
    probe[:3, 3] = [3.0, 4.0, 1.5]
    np.testing.assert_allclose(back.alignment.to_floor(probe)[:3, 3], [2.0, 6.0, 1.5], atol=1e-9)
    raw = (tmp_path / "state.sqlite3").read_bytes()
    assert token.encode() not in raw  # only its digest is stored
