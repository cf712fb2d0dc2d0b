"""Stateless frame requests and localization replicas: the prior a frame carries, unpinned workers, Ray."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import numpy as np
import pytest

from evac.core.trajectory import quaternion_xyzw, read_tum
from evac.server.errors import InvalidInput, Overloaded
from evac.server.localization import Intrinsics, FrameJob, LocalizationPool
from evac.server.messages import parse_frame_upload
from server_oracle import decoded_digests, oracle_backend

FIELDS = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "timestamp": 2.5}


def seven(pose: np.ndarray) -> list[float]:
    return [*pose[:3, 3], *quaternion_xyzw(pose)]


def test_a_frame_carries_its_prior_as_matrices(query_footage):
    truth = read_tum(query_footage / "groundtruth.txt")
    pose, device = truth.poses[3], truth.poses[5]
    upload = parse_frame_upload({**FIELDS, "prior_pose": seven(pose), "prior_ts": 2.3,
                                 "prior_device_pose": ",".join(map(str, seven(device)))}, b"")
    assert upload.prior.timestamp == 2.3
    np.testing.assert_allclose(upload.prior.pose, pose, atol=1e-9)
    np.testing.assert_allclose(upload.prior.device_pose, device, atol=1e-9)
    assert parse_frame_upload(FIELDS, b"").prior is None


@pytest.mark.parametrize("fields, why", [
    ({"prior_ts": 2.0}, "need prior_pose"),
    ({"prior_device_pose": [0, 0, 0, 0, 0, 0, 1]}, "need prior_pose"),
    ({"prior_pose": [0, 0, 0, 0, 0, 0, 1]}, "prior_ts"),
    ({"prior_pose": [0, 0, 0, 0, 0, 1], "prior_ts": 2.0}, "7 numbers"),
    ({"prior_pose": [0, 0, 0, 0, 0, 0, 2], "prior_ts": 2.0}, "unit quaternion"),
    ({"prior_pose": [0, 0, 0, 0, 0, 0, 1], "prior_ts": "nan"}, "finite"),
    ({"prior_pose": [0, 0, 0, 0, 0, 0, 1], "prior_ts": 2.0, "prior_device_pose": "1,2,x"}, "number"),
])
def test_a_malformed_prior_is_refused(fields, why):
    with pytest.raises(InvalidInput, match=why):
        parse_frame_upload({**FIELDS, **fields}, b"")


def frame_jobs(footage, count: int) -> list[FrameJob]:
    frames = sorted((footage / "frames").iterdir())[:count]
    return [FrameJob(client_id="one", image=f.read_bytes(), intrinsics=Intrinsics(fx=500, fy=500, cx=320, cy=240),
                     timestamp=float(i)) for i, f in enumerate(frames)]


@pytest.mark.parametrize("pinned", [True, False])
def test_unpinned_frames_of_one_client_spread_over_the_workers(query_footage, pinned):
    """Two concurrent frames of one client: a pinned client's second frame finds its worker's queue (of
    one) full; unpinned, it goes to the idle worker."""
    pool = LocalizationPool(factory=oracle_backend, args=(decoded_digests(query_footage), 0.3), workers=2,
                            queue_per_worker=1, pinned=pinned)

    async def run() -> list:
        await pool.start()
        try:
            jobs = frame_jobs(query_footage, 2)
            return await asyncio.gather(*(pool.localize(job, worker=0) for job in jobs), return_exceptions=True)
        finally:
            pool.stop()

    outcomes = asyncio.run(run())
    if pinned:
        assert outcomes[0].localized.success and isinstance(outcomes[1], Overloaded)
    else:
        assert all(o.localized.success for o in outcomes)


def test_an_idle_worker_takes_a_frame_slower_than_the_budget(query_footage):
    """Frames that take longer than the budget, one after another: the worker is idle for each, so each is
    localized (refusing them would leave the device without answers for as long as frames stay slow)."""
    pool = LocalizationPool(factory=oracle_backend, args=(decoded_digests(query_footage), 0.3), workers=1,
                            budget_s=0.1)

    async def run() -> list:
        await pool.start()
        try:
            return [await pool.localize(job, worker=0) for job in frame_jobs(query_footage, 3)]
        finally:
            pool.stop()

    assert all(o.localized.success for o in asyncio.run(run()))


QUERY_WALKS = ({"seconds": 10.0, "fps": 5.0, "seed": 11}, {"seconds": 10.0, "fps": 5.0, "seed": 12})
"""Two query walks of the small floor: one through the short sample map's area, one mostly beyond it."""


@pytest.fixture(scope="module")
def live_inputs(small_yaml):
    """The small floor's short sample map (a 40 s mapping walk) and its query walks (rendered, cached)."""
    from evac.harness.samplemap import sample_map
    from evac.synth.footage import cached_walk

    walks = [cached_walk(small_yaml, walk="query", progress=False, **spec) for spec in QUERY_WALKS]
    return sample_map(small_yaml, seconds=40.0, fps=2.5, progress=False), walks


@pytest.mark.slow
def test_a_worker_places_an_unmapped_view_by_the_device_odometry(live_inputs):
    """A device that sends its own poses: after five frames the map places, three blank views (which it cannot)
    are answered from the device's odometry and flagged so; without the device's poses they are not placed."""
    import cv2

    from evac.core.camera import read_camera
    from evac.server.backends import map_localizer

    map_dir, walks = live_inputs
    walk = walks[0]
    camera = read_camera(walk / "camera.yaml")
    truth, device = read_tum(walk / "groundtruth.txt"), read_tum(walk / "device_poses.txt")
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in sorted((walk / "frames").iterdir())[:5]]
    images += [np.zeros_like(images[0])] * 3
    backend = map_localizer(str(map_dir))
    for client, poses in (("tracks itself", device.poses), ("camera only", None)):
        answers = [backend.localize(image, camera, client_id=client, timestamp=float(truth.timestamps[i]),
                                    device_pose=None if poses is None else poses[i]) for i, image in enumerate(images)]
        assert all(a.success and not a.odometry for a in answers[:5])
        if poses is None:
            assert not any(a.success for a in answers[5:])
            continue
        assert all(a.success and a.odometry for a in answers[5:])
        errors = [np.linalg.norm(a.pose[:3, 3] - truth.poses[5 + i, :3, 3]) for i, a in enumerate(answers[5:])]
        assert max(errors) < 0.1, errors


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A local Ray cluster with 2 CPUs on loopback, in a temporary folder; its address."""
    import shutil
    import tempfile

    ray = pytest.importorskip("ray")
    from evac.server.ray_backend import RAY_NAMESPACE

    folder = tempfile.mkdtemp(prefix="ray-")  # short: Ray's socket paths must stay under 108 characters
    paths = os.pathsep.join(p for p in (str(Path(__file__).parent), os.environ.get("PYTHONPATH")) if p)
    ray.init(num_cpus=2, include_dashboard=False, namespace=RAY_NAMESPACE, _temp_dir=folder,
             _node_ip_address="127.0.0.1", configure_logging=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": paths}})  # replicas of this process can load the oracle
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()
        shutil.rmtree(folder, ignore_errors=True)


def frame_replay(url: str, walks, *, transport: str, seconds: float, rate_hz: float) -> dict:
    from evac.harness.replay import ReplayConfig, replay

    from server_oracle import TEST_KEYS

    return replay(ReplayConfig(server=url, footage=walks, clients=len(walks), rate_hz=rate_hz, mode="frames",
                               transport=transport, seconds=seconds, enrolment_key=TEST_KEYS.enrolment))


def server_config(small_yaml, map_dir, **fields):
    from evac.server.config import ServerConfig

    from server_oracle import keys_path

    return ServerConfig(floorplan=small_yaml, map_dir=map_dir, workers=2, keys_file=keys_path(), **fields)


@pytest.mark.slow
def test_ray_replicas_localize_like_worker_processes_and_survive_a_killed_replica(small_yaml, live_inputs,
                                                                                   ray_cluster, tmp_path):
    import os
    import signal
    import threading
    import time

    import ray
    from evac.server.launch import ServerProcess
    from evac.server.localization import worker_ready
    from evac.server.ray_backend import REPLICA_PREFIX

    map_dir, walks = live_inputs
    # closed-loop HTTP at 0.5 Hz: every frame is answered before the next slot (a frame costs 0.1-0.5 s
    # on a loaded machine), so both backends see the same frames
    with ServerProcess(server_config(small_yaml, map_dir), log=tmp_path / "process.log") as url:
        processes = frame_replay(url, walks, transport="http", seconds=12.0, rate_hz=0.5)
    with ServerProcess(server_config(small_yaml, map_dir, backend="ray", ray_address=ray_cluster),
                       log=tmp_path / "ray.log") as url:
        replicas = frame_replay(url, walks, transport="http", seconds=12.0, rate_hz=0.5)
        assert processes["replies"] == replicas["replies"] == processes["sent"] == 12
        assert abs(processes["localized_fraction"] - replicas["localized_fraction"]) <= 0.01
        assert 0.3 <= replicas["localized_fraction"] <= 0.7  # the first walk localizes, the second mostly not

        names = sorted(n for n in ray.util.list_named_actors() if n.startswith(REPLICA_PREFIX))
        assert len(names) == 2
        victim = ray.get_actor(names[0])
        pid = ray.get(victim.call.remote(worker_ready))
        results = {}
        streaming = threading.Thread(target=lambda: results.update(
            frame_replay(url, walks, transport="ws", seconds=6.0, rate_hz=4.0)))
        streaming.start()
        time.sleep(2.5)
        os.kill(pid, signal.SIGKILL)  # the replica dies mid-run; Ray restarts it
        streaming.join()
        assert ray.get(victim.call.remote(worker_ready), timeout=60) != pid  # restarted, serving again
    report = results  # every frame answered: a reply, superseded by a newer frame, or a throttle (503)
    assert 24 <= report["sent"] <= 48  # the client holds frames back while a throttle's Retry-After lasts
    assert report["unanswered"] == 0 and report["errors_total"] == 0
    assert report["replies"] + report["dropped"] + report["throttled"] == report["sent"]
    assert report["replies"] >= 12


@pytest.mark.parametrize("options", [["--replicas", "2"], ["--ray-address", "127.0.0.1:6379"]])
def test_ray_options_need_the_ray_backend(small_yaml, options, capsys):
    from evac.cli import main

    assert main(["serve", "--floorplan", str(small_yaml), *options]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "--backend ray" in error


def test_an_unreachable_ray_cluster_is_refused_before_the_server_starts():
    pytest.importorskip("ray")
    from evac.server.launch import free_port
    from evac.server.ray_backend import RayBackendError, RayLauncher

    address = f"127.0.0.1:{free_port()}"
    with pytest.raises(RayBackendError, match=f"cannot reach the Ray cluster at {address}"):
        RayLauncher(address=address).check()
    RayLauncher(address=None).check()  # a local cluster: nothing to reach yet


def test_the_http_frame_endpoint_reads_the_prior(small_yaml, query_footage):
    import httpx

    from server_oracle import oracle_server, register

    image = sorted((query_footage / "frames").iterdir())[0].read_bytes()
    fields = {key: str(value) for key, value in FIELDS.items()}
    with oracle_server(small_yaml, query_footage, delay_s=0.0, workers=1) as url, httpx.Client(base_url=url) as http:
        headers = register(http)
        post = lambda **extra: http.post("/v1/frames", headers=headers, data={**fields, **extra},
                                         files={"image": ("f.jpg", image, "image/jpeg")})
        assert post(prior_pose="0,0,1.6,0,0,0,1", prior_ts="2.3").status_code == 200
        refused = post(prior_pose="0,0,1.6,0,0,1", prior_ts="2.3")
        assert refused.status_code == 422 and "prior_pose" in refused.text
        assert post(prior_ts="2.3").status_code == 422


@pytest.mark.slow
def test_readiness_sees_a_killed_replica_until_ray_restarts_it(small_yaml, query_footage, ray_cluster):
    import os
    import signal
    import time

    import httpx

    from server_oracle import oracle_server

    def wait_for(url: str, status: int) -> dict:
        deadline = time.monotonic() + 60
        while (answer := httpx.get(url + "/readyz")).status_code != status and time.monotonic() < deadline:
            time.sleep(0.1)
        assert answer.status_code == status, answer.text
        return answer.json()

    with oracle_server(small_yaml, query_footage, delay_s=0.0, workers=2, backend="ray",
                       ray_address=ray_cluster) as url:
        ready = wait_for(url, 200)
        assert [w["alive"] for w in ready["workers"]] == [True, True] and all(w["pid"] for w in ready["workers"])
        victim = ready["workers"][1]["pid"]
        os.kill(victim, signal.SIGKILL)
        answer = wait_for(url, 503)
        assert answer["workers"][1]["alive"] is False and answer["reasons"] == [
            f"localization worker 1 (pid {victim}) is not alive"]
        ready = wait_for(url, 200)  # Ray restarted the replica; it answers its health check again
        assert ready["workers"][1]["pid"] != victim and ready["reasons"] == []


@pytest.mark.slow
def test_more_replicas_than_the_cluster_has_cpus_are_refused(ray_cluster):
    from evac.server.ray_backend import RayBackendError, RayLauncher

    with pytest.raises(RayBackendError, match="has 2 CPUs, 3 replicas need one each"):
        RayLauncher(address=ray_cluster).join(3)
