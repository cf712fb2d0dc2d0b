"""Keys and scopes: who may call what, keys.json on first start, and devices that survive a restart."""

from __future__ import annotations

import asyncio
import json
import stat

import httpx
import msgpack
import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from evac.core.trajectory import quaternion_xyzw, read_tum
from evac.core.keys import KEYS_FILE, KeysError, bearer_headers, read_keys
from evac.server.auth import server_keys
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service
from server_oracle import OPERATOR, TEST_KEYS, keys_path, oracle_server, register

POSE = {"timestamp": 0, "position": [3.0, 7.0, 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}


@pytest.fixture(scope="module")
def pose_server(small_yaml):
    with BackgroundServer(build_service(ServerConfig(floorplan=small_yaml, keys_file=keys_path()))) as url:
        yield url


def test_each_endpoint_takes_its_own_credentials_only(pose_server):
    with httpx.Client(base_url=pose_server, timeout=20) as http:
        device = register(http)
        enrolment, wrong = bearer_headers(TEST_KEYS.enrolment), bearer_headers("not-a-key-of-this-server")
        status = lambda method, path, headers, **kw: http.request(method, path, headers=headers, **kw).status_code
        matrix = {  # (method, path, body): {credentials: expected status}
            ("POST", "/v1/clients", None): {None: 401, "wrong": 401, "device": 403, "operator": 403, "enrolment": 200},
            ("GET", "/v1/state", None): {None: 401, "wrong": 401, "device": 403, "enrolment": 403, "operator": 200},
            ("GET", "/v1/density", None): {None: 401, "wrong": 401, "device": 403, "enrolment": 403, "operator": 200},
            ("POST", "/v1/poses", "pose"): {None: 401, "wrong": 401, "operator": 403, "enrolment": 403, "device": 200},
            ("GET", "/v1/route?x=3&y=7", None): {None: 401, "wrong": 401, "enrolment": 403, "device": 200,
                                                 "operator": 200},
            ("POST", "/v1/frames", "frame"): {None: 401, "device": 404},  # this server has no map
        }
        credentials = {None: {}, "wrong": wrong, "device": device, "operator": OPERATOR, "enrolment": enrolment}
        bodies = {None: {}, "pose": {"json": POSE},
                  "frame": {"data": {"fx": "500", "fy": "500", "cx": "320", "cy": "240", "timestamp": "0"},
                            "files": {"image": ("f.jpg", b"\xff\xd8\xff", "image/jpeg")}}}
        for (method, path, body), expected in matrix.items():
            got = {who: status(method, path, credentials[who], **bodies[body]) for who in expected}
            assert got == expected, (method, path)
        assert http.get("/v1/state").headers["www-authenticate"] == "Bearer"
        assert "without a map" in http.post("/v1/frames", headers=device, **bodies["frame"]).json()["detail"]


def test_the_stream_refuses_the_servers_keys(pose_server):
    async def first_answer(secret: str) -> dict:
        async with connect(pose_server.replace("http", "ws", 1) + "/v1/stream",
                           additional_headers=bearer_headers(secret)) as websocket:
            await websocket.send(msgpack.packb({"type": "pose", "seq": 1, **POSE}))
            return msgpack.unpackb(await asyncio.wait_for(websocket.recv(), 10))

    for key in (TEST_KEYS.operator, TEST_KEYS.enrolment):
        with pytest.raises(InvalidStatus) as refused:  # closed before the handshake is accepted
            asyncio.run(first_answer(key))
        assert refused.value.response.status_code == 403
    with httpx.Client(base_url=pose_server) as http:
        token = register(http)["Authorization"].split()[1]
    assert asyncio.run(first_answer(token))["type"] == "reply"


def test_openapi_declares_the_bearer_schemes_and_error_answers(pose_server):
    schema = httpx.get(pose_server + "/openapi.json").json()
    assert set(schema["components"]["securitySchemes"]) == {"enrolmentKey", "deviceToken", "operatorKey"}
    paths = schema["paths"]
    assert paths["/v1/clients"]["post"]["security"] == [{"enrolmentKey": []}]
    assert paths["/v1/state"]["get"]["security"] == [{"operatorKey": []}]
    for path, method in (("/v1/frames", "post"), ("/v1/poses", "post"), ("/v1/state", "get")):
        assert {"401", "403"} <= set(paths[path][method]["responses"]), path
    assert {"404", "413", "503"} <= set(paths["/v1/frames"]["post"]["responses"])


def test_first_start_writes_private_keys_and_keeps_them(tmp_path):
    keys = server_keys(tmp_path, None)
    path = tmp_path / KEYS_FILE
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert server_keys(tmp_path, None) == keys == read_keys(path)
    assert keys.enrolment != keys.operator and len(keys.operator) >= 32
    assert server_keys(tmp_path, keys_path()) == TEST_KEYS  # --keys FILE wins
    (tmp_path / "bad.json").write_text(json.dumps({"enrolment": "short"}))
    with pytest.raises(KeysError, match="at least 16"):
        read_keys(tmp_path / "bad.json")


def test_a_token_and_its_alignment_survive_a_restart(small_yaml, query_footage, tmp_path):
    """Enrol and align a device, restart on the same state folder: its token and device frame still work."""
    from evac.core.camera import read_camera

    truth = read_tum(query_footage / "groundtruth.txt")
    frames = [p.read_bytes() for p in sorted((query_footage / "frames").iterdir())]
    camera = read_camera(query_footage / "camera.yaml")
    device = truth.poses.copy()
    device[:, :3, 3] += [4.0, -1.0, 0.0]  # the device's own frame: the floorplan shifted
    state = tmp_path / "state"

    def served():
        return oracle_server(small_yaml, query_footage, delay_s=0.0, workers=1, alignment_interval_s=0.0,
                             state_dir=state, keys_file=None)

    def device_pose_body(index: int) -> dict:
        return {"timestamp": float(truth.timestamps[index]), "position": device[index][:3, 3].tolist(),
                "orientation": quaternion_xyzw(device[index]).tolist(), "frame": "device"}

    with served() as url, httpx.Client(base_url=url, timeout=20) as http:
        keys = read_keys(state / KEYS_FILE)
        headers = register(http, "headset", enrolment=keys.enrolment)
        for i in range(0, 10, 2):
            pose = ",".join(map(str, [*device[i][:3, 3], *quaternion_xyzw(device[i])]))
            response = http.post("/v1/frames", headers=headers, files={"image": ("f.jpg", frames[i], "image/jpeg")},
                                 data={"fx": str(camera.fx), "fy": str(camera.fy), "cx": str(camera.cx),
                                       "cy": str(camera.cy), "timestamp": str(truth.timestamps[i]), "device_pose": pose})
            assert response.json()["success"], response.text
    with served() as url, httpx.Client(base_url=url, timeout=20) as http:
        assert read_keys(state / KEYS_FILE) == keys
        reply = http.post("/v1/poses", headers=headers, json=device_pose_body(12))
        assert reply.status_code == 200, reply.text
        np.testing.assert_allclose(reply.json()["pose"]["position"], truth.poses[12][:3, 3], atol=0.02)
        clients = http.get("/v1/state", headers=bearer_headers(keys.operator)).json()["clients"]
        assert [c["name"] for c in clients] == ["headset"]
