"""The device client library against servers on loopback: typed replies, conventions, re-enrolment,
throttling and reconnection."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest

from evac.core.keys import KeysError, read_keys
from evac.client import AsyncClient, Client, ClientConfig, ClientError, Dropped, Reply, Throttled
from evac.core.camera import read_camera
from evac.core.conventions import Convention, from_project
from evac.core.trajectory import pose_matrix, quaternion_xyzw, read_tum
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service, free_port
from server_oracle import TEST_KEYS, keys_path, oracle_server
from truth import assert_poses_close


@pytest.fixture(scope="module")
def walk(query_footage):
    frames = [p.read_bytes() for p in sorted((query_footage / "frames").iterdir())]
    return frames, read_tum(query_footage / "groundtruth.txt"), read_camera(query_footage / "camera.yaml")


@pytest.fixture(scope="module")
def oracle(small_yaml, query_footage):
    """One oracle worker taking 0.2 s a frame, with room for one frame: a burst overloads it (a 1 s frame budget,
    so that a frame waiting behind one other is answered)."""
    with oracle_server(small_yaml, query_footage, delay_s=0.2, workers=1, queue_per_worker=1,
                       frame_budget_s=1.0) as url:
        yield url


def reply_pose(reply: Reply):
    return pose_matrix(reply.pose.position, reply.pose.orientation)


def test_frames_and_poses_get_typed_replies_with_the_true_pose(oracle, walk):
    frames, truth, camera = walk
    with Client(ClientConfig(server=oracle, name="typed", enrolment_key=TEST_KEYS.enrolment)) as client:
        reply = client.send_frame(frames[2], camera, timestamp=float(truth.timestamps[2]))
        assert isinstance(reply, Reply) and reply.success and client.id is not None
        assert_poses_close(reply_pose(reply), truth.poses[2], translation_m=1e-3, rotation_deg=0.01)
        assert reply.confidence == 1.0 and reply.position_std_m == 0.0 and reply.route.exit in {"W", "E"}
        assert reply.route.waypoints[0] == pytest.approx(tuple(truth.poses[2][:2, 3]), abs=1e-3)
        assert reply.latency_s > 0.2  # the oracle's pretend work
        unity = pose_matrix(*from_project(Convention.UNITY, truth.poses[4][:3, 3], quaternion_xyzw(truth.poses[4])))
        pose_reply = client.send_pose(unity, timestamp=3.0, convention=Convention.UNITY)
        assert pose_reply.success and pose_reply.confidence is None and pose_reply.alignment is None
        assert_poses_close(reply_pose(pose_reply), truth.poses[4], translation_m=1e-3, rotation_deg=0.01)


def test_a_refused_token_registers_again_over_http_and_the_stream(oracle, walk):
    _, truth, _ = walk
    with Client(ClientConfig(server=oracle, name="expired", enrolment_key=TEST_KEYS.enrolment)) as client:
        client.register()
        client.inner.token = "not-a-token"
        assert isinstance(client.send_pose(truth.poses[0], timestamp=1.0), Reply)
        assert client.inner.registrations == 2
        client.inner.token = "not-a-token"
        with client.stream() as stream:
            assert stream.send_pose(truth.poses[1], timestamp=2.0) == 0
            answer = stream.next_answer(10.0)
        assert isinstance(answer, Reply) and answer.seq == 0 and client.inner.registrations == 3
    strict = ClientConfig(server=oracle, reenrol=False, enrolment_key=TEST_KEYS.enrolment)
    with Client(strict) as client:
        client.register()
        client.inner.token = "not-a-token"
        assert client.send_pose(truth.poses[0], timestamp=1.0).status == 401


def test_the_stream_honours_throttle_and_never_sends_a_frame_the_server_would_drop(oracle, walk):
    frames, truth, camera = walk

    async def burst(max_in_flight):
        answers = []
        config = ClientConfig(server=oracle, max_frames_in_flight=max_in_flight, enrolment_key=TEST_KEYS.enrolment)
        async with AsyncClient(config) as client, client.stream(on_answer=answers.append) as stream:
            for i in range(10):  # within milliseconds: the worker takes 0.2 s a frame
                await stream.send_frame(frames[i], camera, timestamp=float(truth.timestamps[i]))
            await stream.drain(10.0)
            return answers, stream.counts

    answers, counts = asyncio.run(burst(2))
    assert counts.sent == 2 and counts.skipped_in_flight == 8 and not any(isinstance(a, Dropped) for a in answers)
    assert [a.success for a in answers] == [True, True]
    answers, counts = asyncio.run(burst(None))
    assert counts.sent == 10 and sum(isinstance(a, Dropped) for a in answers) >= 8

    async def overload():
        """Two devices at once on a worker with room for one frame: one is throttled, then holds its frames."""
        config = ClientConfig(server=oracle, max_frames_in_flight=None, enrolment_key=TEST_KEYS.enrolment)
        async with AsyncClient(config) as first, AsyncClient(config) as second:
            await asyncio.gather(first.register(), second.register())
            answers = await asyncio.gather(*(c.send_frame(frames[0], camera, timestamp=0.0) for c in (first, second)))
            throttled = next(c for c, a in zip((first, second), answers) if isinstance(a, Throttled))
            async with throttled.stream() as stream:
                held = await stream.send_frame(frames[1], camera, timestamp=0.1)
            started = time.monotonic()
            await throttled.send_frame(frames[1], camera, timestamp=0.2)  # HTTP waits out the Retry-After
            return answers, held, stream.counts, time.monotonic() - started

    answers, held, counts, waited = asyncio.run(overload())
    assert sorted(type(a).__name__ for a in answers) == ["Reply", "Throttled"]
    assert held is None and counts.skipped_throttled == 1 and waited >= 0.5


def test_the_stream_reconnects_to_a_restarted_server_and_registers_again(small_yaml, walk):
    _, truth, _ = walk
    port = free_port()
    servers = [BackgroundServer(build_service(ServerConfig(floorplan=small_yaml, keys_file=keys_path())), port=port) for _ in range(2)]

    async def session():
        config = ClientConfig(server=f"http://127.0.0.1:{port}", backoff_s=0.1, attempts=30,
                              enrolment_key=TEST_KEYS.enrolment)
        replies = []
        async with AsyncClient(config) as client, client.stream(on_answer=replies.append) as stream:
            await stream.send_pose(truth.poses[0], timestamp=1.0)
            await stream.drain(5.0)
            await asyncio.to_thread(servers[0].__exit__, None, None, None)
            await asyncio.to_thread(servers[1].__enter__)
            deadline = time.monotonic() + 20
            while stream.counts.reconnects == 0:
                assert time.monotonic() < deadline and stream.failure is None, "no reconnect"
                await asyncio.sleep(0.05)
            await stream.send_pose(truth.poses[1], timestamp=2.0)
            await stream.drain(5.0)
        return replies, stream.counts, client.registrations

    servers[0].__enter__()
    try:
        replies, counts, registrations = asyncio.run(session())
    finally:
        servers[1].__exit__(None, None, None)
    assert [r.frame_ts for r in replies] == [1.0, 2.0] and all(r.success for r in replies)
    assert counts.reconnects == 1 and counts.sent == 2 and registrations == 2  # the new server knew no token


def test_an_unreachable_server_is_a_client_error_and_keys_files_are_checked(tmp_path):
    config = ClientConfig(server=f"http://127.0.0.1:{free_port()}", attempts=2, backoff_s=0.01)
    with Client(config) as client, pytest.raises(ClientError, match="cannot reach"):
        client.register()
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({"enrolment": "enrolment-key-0001", "operator": "operator-key-00002"}))
    assert read_keys(keys).enrolment == "enrolment-key-0001"
    keys.write_text("{}")
    with pytest.raises(KeysError, match="'enrolment' must be"):
        read_keys(keys)


def test_registration_sends_the_enrolment_key_when_given():
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.headers.get("authorization"))
        return httpx.Response(200, json={"id": "c0", "token": "device-token"})

    async def register(key):
        transport = httpx.AsyncClient(transport=httpx.MockTransport(handler), base_url="http://evac.test")
        async with transport, AsyncClient(ClientConfig(server="http://evac.test", enrolment_key=key),
                                          http=transport) as client:
            await client.register()
            return client.authorization

    assert asyncio.run(register("enrol-123")) == {"Authorization": "Bearer device-token"}
    asyncio.run(register(None))
    assert seen == ["Bearer enrol-123", None]


def test_a_client_whose_token_expired_mid_stream_registers_again_and_reconnects(small_yaml, walk):
    _, truth, _ = walk

    async def session(url):
        answers = []
        async with AsyncClient(ClientConfig(server=url, backoff_s=0.05, enrolment_key=TEST_KEYS.enrolment)) as client, \
                client.stream(on_answer=answers.append) as stream:
            await stream.send_pose(truth.poses[0], timestamp=1.0)
            await stream.drain(5.0)
            await asyncio.sleep(1.5)  # longer than the token's lifetime
            await stream.send_pose(truth.poses[1], timestamp=2.0)
            await stream.drain(5.0)
            deadline = time.monotonic() + 10
            while stream.counts.reconnects == 0:
                assert time.monotonic() < deadline, "no reconnect"
                await asyncio.sleep(0.05)
            await stream.send_pose(truth.poses[2], timestamp=3.0)
            await stream.drain(5.0)
            return answers, client.registrations

    with BackgroundServer(build_service(ServerConfig(floorplan=small_yaml, token_ttl_s=1.0, keys_file=keys_path()))) as url:
        answers, registrations = asyncio.run(session(url))
    assert [type(a).__name__ for a in answers] == ["Reply", "Refused", "Reply"]
    assert answers[1].status == 401 and registrations == 2


def test_a_stream_with_a_callback_keeps_no_answers():
    """Answers go to ``on_answer`` or wait for ``next_answer``, not both (a load generator's 500 streams once
    kept 1,024 answers each, and its garbage collections grew to 0.2 s)."""
    seen = []
    client = AsyncClient(ClientConfig(server="http://127.0.0.1:9"))
    with_callback, without = client.stream(on_answer=seen.append), client.stream()
    for stream in (with_callback, without):
        for seq in range(3):
            stream.deliver({"type": "dropped", "seq": seq, "frame_ts": 0.0, "detail": "superseded"})
    assert [a.seq for a in seen] == [0, 1, 2] and with_callback.queue.empty()
    assert without.queue.qsize() == 3 and isinstance(without.queue.get_nowait(), Dropped)
