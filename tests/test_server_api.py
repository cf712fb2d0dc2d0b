"""The /v1 API over loopback: replies, routes, and every kind of bad input refused without harm."""

from __future__ import annotations

import asyncio
import json
import math
import time

import httpx
import msgpack
import numpy as np
import pytest
from websockets.asyncio.client import connect

from evac.core.camera import read_camera
from evac.core.conventions import Convention, from_project
from evac.core.trajectory import pose_matrix, quaternion_xyzw, read_tum
from evac.floorplan.io import load
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service
from server_oracle import OPERATOR, keys_path, oracle_server, register
from truth import assert_poses_close

DELAY_S = 0.15
MAX_IMAGE_BYTES = 400_000


@pytest.fixture(scope="module")
def server(small_yaml, query_footage):
    """One oracle worker with a queue of one frame, so a second concurrent frame overloads it."""
    with oracle_server(small_yaml, query_footage, delay_s=DELAY_S, workers=1, queue_per_worker=1,
                       max_image_bytes=MAX_IMAGE_BYTES, alignment_interval_s=0.0) as url:
        yield url


@pytest.fixture()
def http(server):
    with httpx.Client(base_url=server, timeout=20) as client:
        yield client


@pytest.fixture(scope="module")
def walk(query_footage):
    """Frames (bytes), ground truth and intrinsics of the rendered walk."""
    frames = [p.read_bytes() for p in sorted((query_footage / "frames").iterdir())]
    return frames, read_tum(query_footage / "groundtruth.txt"), read_camera(query_footage / "camera.yaml")


def intrinsics(camera) -> dict[str, str]:
    return {"fx": str(camera.fx), "fy": str(camera.fy), "cx": str(camera.cx), "cy": str(camera.cy)}


def post_frame(http, headers, image: bytes, camera, *, timestamp: float = 0.0, **fields):
    data = {**intrinsics(camera), "timestamp": str(timestamp), **fields}
    return http.post("/v1/frames", headers=headers, data={k: v for k, v in data.items() if v is not None},
                     files={"image": ("frame.jpg", image, "image/jpeg")})


def pose_body(pose: np.ndarray, *, timestamp: float = 1.0, frame: str = "floorplan") -> dict:
    return {"timestamp": timestamp, "position": pose[:3, 3].tolist(), "orientation": quaternion_xyzw(pose).tolist(),
            "frame": frame}


def assert_good_client_served(http, walk) -> None:
    """A fresh, well-behaved client still gets a localized pose and a route."""
    frames, truth, camera = walk
    response = post_frame(http, register(http, "good"), frames[0], camera, timestamp=float(truth.timestamps[0]))
    assert response.status_code == 200, response.text
    assert response.json()["success"] is True
    assert response.json()["route"]["exit"] in {"W", "E"}


def test_frame_reply_has_the_pose_of_the_frame_and_a_route_to_an_exit(http, walk, small_yaml):
    frames, truth, camera = walk
    headers = register(http)
    response = post_frame(http, headers, frames[3], camera, timestamp=float(truth.timestamps[3]))
    assert response.status_code == 200, response.text
    reply = response.json()
    assert set(reply) == {"success", "pose", "confidence", "position_std_m", "odometry", "frame_ts", "route",
                          "alignment", "density_version"}
    assert reply["success"] is True and reply["odometry"] is False
    assert reply["frame_ts"] == pytest.approx(truth.timestamps[3])
    assert reply["confidence"] == 1.0 and reply["position_std_m"] == 0.0 and reply["alignment"] is None
    np.testing.assert_allclose(reply["pose"]["position"], truth.poses[3][:3, 3], atol=1e-3)
    forward = truth.poses[3][:3, 2]
    assert reply["pose"]["heading_deg"] == pytest.approx(math.degrees(math.atan2(forward[1], forward[0])) % 360, abs=0.05)
    route = reply["route"]
    assert set(route) == {"exit", "waypoints", "eta_s", "instructions", "gates"}
    np.testing.assert_allclose(route["waypoints"][0], truth.poses[3][:2, 3], atol=1e-3)
    plan = load(small_yaml)
    exit_region = next(e for e in plan.exits if e.name == route["exit"])
    xmin, ymin, xmax, ymax = exit_region.bounds
    end = route["waypoints"][-1]
    assert xmin - plan.resolution <= end[0] <= xmax + plan.resolution
    assert ymin - plan.resolution <= end[1] <= ymax + plan.resolution
    assert route["eta_s"] > 0 and route["instructions"][-1] == f"Leave through exit {route['exit']}"


def test_unknown_view_is_reported_unlocalized_without_a_pose(http, walk):
    frames, truth, camera = walk
    noise = np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8)
    import cv2

    image = cv2.imencode(".png", noise)[1].tobytes()
    response = post_frame(http, register(http), image, camera)
    assert response.status_code == 200
    assert response.json()["success"] is False and response.json()["pose"] is None
    assert response.json()["confidence"] == 0.0 and response.json()["position_std_m"] is None


def test_pose_report_gets_the_same_reply_shape(http, walk):
    _, truth, _ = walk
    response = http.post("/v1/poses", headers=register(http), json=pose_body(truth.poses[5]))
    assert response.status_code == 200, response.text
    reply = response.json()
    assert reply["success"] is True and reply["route"]["exit"] in {"W", "E"}
    assert reply["confidence"] is None and reply["position_std_m"] is None
    np.testing.assert_allclose(reply["pose"]["orientation"], quaternion_xyzw(truth.poses[5]), atol=1e-6)


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer not-a-token"}, {"Authorization": "Basic abc"}])
def test_missing_or_wrong_token_is_401(http, walk, headers):
    _, truth, camera = walk
    assert http.post("/v1/poses", headers=headers, json=pose_body(truth.poses[0])).status_code == 401
    response = post_frame(http, headers, walk[0][0], camera)
    assert response.status_code == 401 and response.headers["www-authenticate"] == "Bearer"
    assert_good_client_served(http, walk)


@pytest.mark.parametrize("image, why", [(b"", "empty"), (b"\xff\xd8\xff" + b"\x00" * 5000, "cannot be decoded"),
                                        (b"GIF89a not an image", "neither JPEG nor PNG")])
def test_corrupt_or_empty_image_is_400(http, walk, image, why):
    response = post_frame(http, register(http), image, walk[2])
    assert response.status_code == 400 and why in response.json()["detail"]
    assert_good_client_served(http, walk)


def test_truncated_jpeg_is_400(http, walk):
    response = post_frame(http, register(http), walk[0][0][:2000], walk[2])
    assert response.status_code == 400
    assert_good_client_served(http, walk)


@pytest.mark.parametrize("fields", [{"fx": None}, {"fx": "nan"}, {"fy": "-500"}, {"cx": "inf"}, {"cx": "5000"},
                                    {"timestamp": "nan"}, {"dist": "0.1,0.2,0.3"}, {"fx": "abc"}])
def test_missing_or_invalid_intrinsics_are_422(http, walk, fields):
    frames, _, camera = walk
    data = {**intrinsics(camera), "timestamp": "0", **fields}
    response = http.post("/v1/frames", headers=register(http), data={k: v for k, v in data.items() if v is not None},
                         files={"image": ("frame.jpg", frames[0], "image/jpeg")})
    assert response.status_code == 422, response.text
    assert_good_client_served(http, walk)


@pytest.mark.parametrize("change", [{"position": [float("nan"), 1.0, 1.6]}, {"position": [1.0, float("inf"), 1.6]},
                                    {"orientation": [0.0, 0.0, 0.0, 0.0]}, {"orientation": [0.0, 0.0, 0.0, 3.0]},
                                    {"timestamp": float("nan")}, {"position": [1.0, 2.0]}, {"frame": "map"}])
def test_nan_inf_or_malformed_pose_is_422(http, walk, change):
    body = {**pose_body(walk[1].poses[0]), **change}
    response = http.post("/v1/poses", headers={**register(http), "Content-Type": "application/json"},
                         content=json.dumps(body))  # json.dumps writes NaN / Infinity literals
    assert response.status_code == 422, response.text
    assert_good_client_served(http, walk)


def test_image_above_the_size_limit_is_413(http, walk):
    big = walk[0][0] + b"\x00" * MAX_IMAGE_BYTES
    response = post_frame(http, register(http), big, walk[2])
    assert response.status_code == 413 and "limit" in response.json()["detail"]
    assert_good_client_served(http, walk)


def test_full_worker_queue_is_503_with_retry_after(server, http, walk):
    frames, truth, camera = walk

    async def burst() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=server, timeout=20) as client:
            headers = register(http)
            return await asyncio.gather(*(client.post(
                "/v1/frames", headers=headers, data={**intrinsics(camera), "timestamp": str(truth.timestamps[i])},
                files={"image": ("f.jpg", frames[i], "image/jpeg")}) for i in range(4)))

    statuses = [r.status_code for r in asyncio.run(burst())]
    assert 200 in statuses and 503 in statuses, statuses
    refused = next(r for r in asyncio.run(burst()) if r.status_code == 503)
    assert int(refused.headers["retry-after"]) >= 1
    assert_good_client_served(http, walk)


def test_device_frame_poses_need_alignment_then_map_through_it(http, walk):
    frames, truth, camera = walk
    headers = register(http)
    # the device's private frame: rotated 30 degrees about z and shifted
    angle = math.radians(30)
    device_from_floor = np.eye(4)
    device_from_floor[:3, :3] = [[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
    device_from_floor[:3, 3] = [5.0, -2.0, 0.0]
    device = np.einsum("ij,njk->nik", device_from_floor, truth.poses)
    early = http.post("/v1/poses", headers=headers, json=pose_body(device[0], frame="device"))
    assert early.status_code == 409
    for i in range(0, 12, 2):
        fields = {"device_pose": ",".join(map(str, [*device[i][:3, 3], *quaternion_xyzw(device[i])]))}
        assert post_frame(http, headers, frames[i], camera, timestamp=float(truth.timestamps[i]), **fields).json()["success"]
    reply = http.post("/v1/poses", headers=headers, json=pose_body(device[13], frame="device")).json()
    np.testing.assert_allclose(reply["pose"]["position"], truth.poses[13][:3, 3], atol=0.02)
    alignment = reply["alignment"]
    floor_from_device = np.linalg.inv(device_from_floor)
    np.testing.assert_allclose(alignment["matrix"], floor_from_device, atol=0.02)
    np.testing.assert_allclose(alignment["translation"], floor_from_device[:3, 3], atol=0.02)
    assert alignment["scale"] == 1.0 and alignment["convention"] == "opencv" and alignment["pairs"] == 6
    assert 0 <= alignment["residual_m"] < 0.01 and 0 <= alignment["age_s"] < 30


def test_an_arkit_device_is_aligned_and_its_poses_map_through_its_own_axes(http, walk):
    """ARKit poses (y up, camera looks -z) of the walk in a shifted ARKit world: frames align the device,
    its pose reports land on the walk's ground truth, and the alignment's matrix maps ARKit positions."""
    frames, truth, camera = walk
    headers = register(http)
    offset = np.array([1.0, 0.0, -3.0])  # the ARKit session's origin, in ARKit axes
    arkit = [from_project(Convention.ARKIT, pose[:3, 3], quaternion_xyzw(pose)) for pose in truth.poses]
    arkit = [(np.add(position, offset).tolist(), quaternion) for position, quaternion in arkit]
    for i in range(0, 12, 2):
        fields = {"device_pose": ",".join(map(str, [*arkit[i][0], *arkit[i][1]])), "convention": "arkit"}
        assert post_frame(http, headers, frames[i], camera, timestamp=float(truth.timestamps[i]), **fields).json()["success"]
    body = {"timestamp": 2.0, "position": arkit[13][0], "orientation": arkit[13][1], "frame": "device",
            "convention": "arkit"}
    reply = http.post("/v1/poses", headers=headers, json=body).json()
    assert_poses_close(pose_matrix(reply["pose"]["position"], reply["pose"]["orientation"]), truth.poses[13],
                       translation_m=0.02, rotation_deg=0.5)
    matrix = np.array(reply["alignment"]["matrix"])
    assert reply["alignment"]["convention"] == "arkit"
    np.testing.assert_allclose(matrix[:3, :3] @ arkit[13][0] + matrix[:3, 3], truth.poses[13][:3, 3], atol=0.02)
    bad = {**body, "convention": "directx"}
    refused = http.post("/v1/poses", headers=headers, json=bad)
    assert refused.status_code == 422 and "convention" in refused.text


def test_route_density_state_health_metrics_and_docs(http, walk, small_yaml):
    _, truth, _ = walk
    headers = register(http, "state-probe")
    http.post("/v1/poses", headers=headers, json=pose_body(truth.poses[0]))
    x, y = truth.poses[0][:2, 3]
    route = http.get("/v1/route", params={"x": x, "y": y}, headers=headers).json()["route"]
    assert route["exit"] in {"W", "E"} and route["instructions"][0].startswith("Walk")
    assert http.get("/v1/route", params={"x": -50, "y": 3}, headers=headers).status_code == 422
    assert http.get("/v1/route", params={"x": "nan", "y": 3}, headers=OPERATOR).status_code == 422
    time.sleep(0.5)  # a tick
    density = http.get("/v1/density", headers=OPERATOR).json()
    plan = load(small_yaml)
    grid = np.array(density["grid"])
    assert grid.shape == plan.shape and grid.max() > 0 and (grid[~plan.free] == 0).all()
    row, col = plan.world_to_cell(np.array([x, y]))
    assert grid[row, col] > 0
    png = http.get("/v1/density", params={"format": "png"}, headers=OPERATOR)
    assert png.headers["content-type"] == "image/png" and png.content.startswith(b"\x89PNG")
    state = http.get("/v1/state", headers=OPERATOR).json()
    probe = next(c for c in state["clients"] if c["name"] == "state-probe")
    assert probe["exit"] == route["exit"] and probe["source"] == "pose"
    assert sum(e["assigned"] for e in state["exits"]) == sum(1 for c in state["clients"] if c["exit"])
    assert http.get("/healthz").json()["ok"] is True
    metrics = http.get("/metrics").text
    for name in ("evac_request_latency_seconds_bucket", "evac_frames_per_second", "evac_queue_depth{worker=\"0\"}",
                 "evac_localized_fraction", "evac_frames_total", "evac_loop_lag_seconds_count", "evac_master_cpu_seconds"):
        assert name in metrics
    paths = http.get("/openapi.json").json()["paths"]
    assert {"/v1/clients", "/v1/frames", "/v1/poses", "/v1/route", "/v1/density", "/v1/state"} <= set(paths)
    assert http.get("/docs").status_code == 200


async def ws_exchange(url: str, token: str, messages: list[bytes], *, expect: int, timeout: float = 20) -> list[dict]:
    answers = []
    async with connect(url.replace("http", "ws", 1) + "/v1/stream",
                       additional_headers={"Authorization": f"Bearer {token}"}) as websocket:
        for message in messages:
            await websocket.send(message)
        while len(answers) < expect:
            answers.append(msgpack.unpackb(await asyncio.wait_for(websocket.recv(), timeout)))
    return answers


def frame_message(seq: int, image: bytes, camera, timestamp: float) -> bytes:
    return msgpack.packb({"type": "frame", "seq": seq, "image": image, "fx": camera.fx, "fy": camera.fy,
                          "cx": camera.cx, "cy": camera.cy, "timestamp": timestamp})


def token_of(http) -> str:
    return register(http)["Authorization"].split()[1]


def test_stream_answers_every_message_once_and_the_latest_frame_wins(server, http, walk):
    frames, truth, camera = walk
    messages = [frame_message(i, frames[i], camera, float(truth.timestamps[i])) for i in range(5)]
    pose = pose_body(truth.poses[6])
    messages += [msgpack.packb({"type": "pose", "seq": 5, **pose}), b"\x00garbage", msgpack.packb([1, 2])]
    answers = asyncio.run(ws_exchange(server, token_of(http), messages, expect=8))
    by_seq = {}
    for answer in answers:
        by_seq.setdefault(answer.get("seq"), []).append(answer)
    assert sorted(k for k in by_seq if k is not None) == [0, 1, 2, 3, 4, 5]
    assert all(len(v) == 1 for k, v in by_seq.items() if k is not None)
    kinds = {k: v[0]["type"] for k, v in by_seq.items() if k is not None}
    assert kinds[0] == "reply" and kinds[4] == "reply" and kinds[5] == "reply"
    assert "dropped" in {kinds[1], kinds[2], kinds[3]}
    assert [a["status"] for a in by_seq[None]] == [422, 422]
    np.testing.assert_allclose(by_seq[4][0]["pose"]["position"], truth.poses[4][:3, 3], atol=1e-3)


def test_stream_throttles_when_the_workers_are_full(server, http, walk):
    frames, truth, camera = walk

    async def two_streams() -> list[dict]:
        tokens = [token_of(http), token_of(http)]
        return sum(await asyncio.gather(*(ws_exchange(server, t, [frame_message(0, frames[0], camera, 0.0)], expect=1)
                                          for t in tokens)), [])

    kinds = sorted(a["type"] for a in asyncio.run(two_streams()))
    assert kinds == ["reply", "throttle"]
    assert_good_client_served(http, walk)


def test_stream_refuses_a_wrong_token(server, http, walk):
    with pytest.raises(Exception):
        asyncio.run(ws_exchange(server, "wrong", [b""], expect=1))
    assert_good_client_served(http, walk)


def test_silent_clients_expire_and_leave_the_density_map(small_yaml):
    service = build_service(ServerConfig(floorplan=small_yaml, client_ttl_s=0.6, tick_hz=10, keys_file=keys_path()))
    with BackgroundServer(service) as url, httpx.Client(base_url=url, headers=OPERATOR) as http:
        body = {"timestamp": 0, "position": [3.0, 7.0, 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}
        assert http.post("/v1/poses", headers=register(http), json=body).status_code == 200
        time.sleep(0.3)
        assert len(http.get("/v1/state").json()["clients"]) == 1
        assert np.array(http.get("/v1/density").json()["grid"]).max() > 0
        time.sleep(1.2)
        assert http.get("/v1/state").json()["clients"] == []
        assert np.array(http.get("/v1/density").json()["grid"]).max() == 0


def test_a_client_standing_in_an_open_exit_is_counted_out_once_and_leaves_the_plan(small_yaml):
    service = build_service(ServerConfig(floorplan=small_yaml, tick_hz=10, keys_file=keys_path()))
    plan = load(small_yaml)
    exit_xy, inside_xy = plan.exits[0].centre, [3.0, 7.0]

    def pose_at(http, headers, xy):
        body = {"timestamp": 0, "position": [*map(float, xy), 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}
        assert http.post("/v1/poses", headers=headers, json=body).status_code == 200

    with BackgroundServer(service) as url, httpx.Client(base_url=url, headers=OPERATOR) as http:
        device = register(http)
        pose_at(http, device, inside_xy)
        assert list(service.positions()) and service.departures.sum() == 0
        for _ in range(2):  # standing there: one departure
            pose_at(http, device, exit_xy)
        state = http.get("/v1/state").json()
        assert [e["departures"] for e in state["exits"]] == [1] + [0] * (len(plan.exits) - 1)
        assert state["clients"][0]["out"] and state["exits"][0]["assigned"] == 0
        assert service.positions() == {} and "evac_departures_total 1.0" in http.get("/metrics").text
        time.sleep(0.3)
        assert np.array(http.get("/v1/density").json()["grid"]).max() == 0
        pose_at(http, device, inside_xy)  # walked back in
        assert list(service.positions()) and not http.get("/v1/state").json()["clients"][0]["out"]
        assert http.post("/v1/hazards", json={"exit": plan.exits[0].name}).status_code == 201
        time.sleep(0.3)  # the re-plan the hazard starts
        pose_at(http, device, exit_xy)  # a closed exit lets nobody out
        assert list(service.positions()) and service.departures.sum() == 1


def test_the_browser_client_and_its_qr_code_are_served(http):
    page = http.get("/client")
    assert page.status_code == 200 and "/static/client.js" in page.text and "/static/msgpack.js" in page.text
    for script in ("client.js", "msgpack.js"):
        assert http.get(f"/static/{script}").status_code == 200
    qr = http.get("/client/qr.svg", params={"key": "enrol me"})
    assert qr.status_code == 200 and qr.headers["content-type"].startswith("image/svg+xml")
    assert qr.content.startswith(b"<?xml") and b"<svg" in qr.content
    assert http.get("/client/qr.svg", params={"key": "k" * 201}).status_code == 422
