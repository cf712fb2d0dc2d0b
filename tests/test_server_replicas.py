"""Stateless frame requests and localization replicas: the prior a frame carries, unpinned workers, Ray."""

from __future__ import annotations

import asyncio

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
