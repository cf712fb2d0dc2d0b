"""Frame localization in workers (the paper's Fig. 8 workers) behind a small interface.

Each worker (a local process here, or a Ray actor: :mod:`evac.server.ray_backend`) loads its backend
(e.g. the map bundle) once and then turns uploaded images into poses. A frame may carry the device's
prior (its last localized pose), so any worker can track it; by default the master still sends a
client's frames to the same worker, whose tracker then also keeps the last frame's matches. The master
bounds the frames in flight per worker: when a worker's queue is full the request is refused (503)
instead of queueing without bound.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from evac.core.camera import Camera, CameraError
from evac.server.config import FRAME_BUDGET_S
from evac.server.errors import BadImage, ImageTooLarge, InvalidInput, Overloaded

IMAGE_SIGNATURES = (b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n")
"""JPEG and PNG magic bytes: anything else is refused before it reaches a worker."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics as a frame upload carries them (the image gives the size)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    def camera(self, width: int, height: int) -> Camera:
        """The full camera for an image of ``width`` x ``height``; InvalidInput when it makes no sense."""
        try:
            camera = Camera(width=width, height=height, fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy,
                            dist=np.asarray(self.dist or (0.0, 0.0, 0.0, 0.0), dtype=float))
        except CameraError as err:
            raise InvalidInput(str(err)) from None
        if not (0 <= self.cx < width and 0 <= self.cy < height):
            raise InvalidInput(f"principal point ({self.cx}, {self.cy}) lies outside the {width}x{height} image")
        return camera


@dataclass(frozen=True)
class Prior:
    """What a device knows of its last localized frame, sent with its next frame so that any worker can
    track it: the camera-to-floorplan pose of that reply, its device timestamp, and the device's own
    camera-to-device-world pose at that time (None when the device does not track itself)."""

    pose: np.ndarray
    timestamp: float
    device_pose: np.ndarray | None = None


@dataclass(frozen=True)
class FrameJob:
    """One frame for a worker: encoded image, intrinsics, device timestamp, the device's own pose of the
    frame (None when it does not track itself) and its prior (None: the worker's memory, if any)."""

    client_id: str
    image: bytes
    intrinsics: Intrinsics
    timestamp: float
    device_pose: np.ndarray | None = None
    prior: Prior | None = None


@dataclass(frozen=True)
class Localized:
    """What a backend found for one frame: a camera-to-floorplan pose, or ``success=False``.

    Attributes:
        success: whether the frame was placed on the map.
        pose: 4x4 camera-to-floorplan (None on failure).
        inliers: 2D-3D inliers of the pose.
        confidence: the localizer's confidence in [0, 1] (0 on failure).
        position_std_m: first-order standard deviation of the camera centre (m; None when unknown).
        odometry: the pose is the device's own odometry from its last visual fix, not a visual fix.
    """

    success: bool
    pose: np.ndarray | None = None
    inliers: int = 0
    confidence: float = 0.0
    position_std_m: float | None = None
    odometry: bool = False


@dataclass(frozen=True)
class FrameOutcome:
    """A worker's answer: the localization, or the request error the frame caused, plus timing."""

    localized: Localized | None
    worker_seconds: float
    error: str | None = None
    error_status: int = 0


class FrameBackend(Protocol):
    """What a worker process runs: built once per worker, then called for every frame."""

    def localize(self, image: np.ndarray, camera: Camera, *, client_id: str, timestamp: float,
                 device_pose: np.ndarray | None = None, prior: Prior | None = None) -> Localized:
        """Pose of one grayscale image, or ``Localized(success=False)``; never a guessed pose."""

    def forget(self, client_id: str) -> None:
        """Drop per-client state (the client expired)."""


BackendFactory = Callable[..., FrameBackend]

_backend: FrameBackend | None = None


def check_image_bytes(data: bytes, *, max_bytes: int) -> None:
    """Cheap checks in the master: non-empty, within the size limit, JPEG or PNG signature."""
    if not data:
        raise BadImage("the image is empty")
    if len(data) > max_bytes:
        raise ImageTooLarge(f"the image has {len(data)} bytes, the limit is {max_bytes}")
    if not data.startswith(IMAGE_SIGNATURES):
        raise BadImage("the image is neither JPEG nor PNG")


def decode_gray(data: bytes) -> np.ndarray:
    """Decode a JPEG/PNG to an 8-bit grayscale image; BadImage when it is corrupt."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None or image.size == 0:
        raise BadImage("the image cannot be decoded (corrupt or truncated JPEG/PNG)")
    return image


def init_worker(factory: BackendFactory, args: tuple) -> None:
    """Pool initializer: one thread for OpenCV and faiss (the workers are the parallelism; OpenMP threads
    of two workers spinning on two cores slowed the whole-school map's start-up and frames), then build the
    backend once for this process."""
    import faiss  # here: the master never searches descriptors

    global _backend
    cv2.setNumThreads(1)
    faiss.omp_set_num_threads(1)
    _backend = factory(*args)


def worker_ready() -> int:
    """Answers once the initializer has run (the backend is loaded): the worker's pid."""
    return os.getpid()


def run_frame_job(job: FrameJob) -> FrameOutcome:
    """Worker side of one frame: decode, validate intrinsics against the image, localize."""
    start = time.perf_counter()
    try:
        image = decode_gray(job.image)
        camera = job.intrinsics.camera(image.shape[1], image.shape[0])
        localized = _backend.localize(image, camera, client_id=job.client_id, timestamp=job.timestamp,
                                      device_pose=job.device_pose, prior=job.prior)
    except (BadImage, InvalidInput) as err:
        return FrameOutcome(None, time.perf_counter() - start, error=str(err), error_status=err.status)
    return FrameOutcome(localized, time.perf_counter() - start)


def forget_client(client_id: str) -> None:
    """Worker side of a client's expiry."""
    _backend.forget(client_id)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (exists and is no zombie; Linux ``/proc``)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


FRAME_TIME_WEIGHT = 0.2
"""Weight of the newest frame in a worker's running mean frame time (about the last five frames count)."""


WATCH_PERIOD_S = 1.0
"""How often the master checks that its workers are alive (``/readyz``)."""


class Shard(Protocol):
    """One worker as the master sees it: started, stopped, called, watched; ``depth`` counts its frames in
    flight, ``pid`` is its process id (0 while unknown)."""

    depth: int
    pid: int

    def start(self) -> None:
        """(Re)start the worker; its backend loads in it."""

    def alive(self) -> bool:
        """Whether the worker was alive when last checked."""

    async def check(self) -> None:
        """Find out whether the worker is alive (and restart it when its backend cannot)."""

    def stop(self) -> None:
        """Stop the worker, cancelling what waits."""

    async def call(self, function: Callable, *args) -> Any:
        """Run a module-level ``function(*args)`` in the worker; Overloaded when the worker is gone."""


class Launcher(Protocol):
    """Where the workers run: opened before the first worker starts, closed after the last one stops."""

    def open(self, workers: int) -> None:
        """Get ready to run ``workers`` workers."""

    def shard(self, factory: BackendFactory, args: tuple, index: int) -> Shard:
        """Worker number ``index``, not started yet."""

    def close(self) -> None:
        """Release what :meth:`open` took."""


@dataclass
class WorkerShard:
    """One single-process executor, the number of its frames waiting or running, and its process id."""

    factory: BackendFactory
    args: tuple
    retry_after_s: int = 1
    executor: ProcessPoolExecutor | None = None
    depth: int = 0
    pid: int = 0

    def alive(self) -> bool:
        """Whether its process runs (False while it restarts after a crash)."""
        return self.executor is not None and self.pid > 0 and process_alive(self.pid)

    async def check(self) -> None:
        """Restart a process that died while idle (a call to a dead one would otherwise be the first to notice)."""
        if self.executor is not None and self.pid > 0 and not process_alive(self.pid):
            self.restart()

    def restart(self) -> None:
        """Replace the process; its id is known again once the new one has loaded its backend."""
        self.stop()
        self.start()
        self.pid = 0
        asyncio.get_running_loop().create_task(self.learn_pid())

    async def learn_pid(self) -> None:
        """Ask the (re)started process for its id (it answers once its backend has loaded)."""
        with contextlib.suppress(BrokenProcessPool):  # died again while loading: the next check restarts it
            self.pid = await asyncio.wrap_future(self.executor.submit(worker_ready))

    def start(self) -> None:
        """(Re)start the process; the backend loads in it."""
        self.executor = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=init_worker, initargs=(self.factory, self.args))

    def stop(self) -> None:
        """Stop the process, cancelling what waits."""
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None

    async def call(self, function: Callable, *args) -> Any:
        """Run ``function`` in the process; a crashed process is restarted and the request refused with 503."""
        executor = self.executor
        try:
            return await asyncio.wrap_future(executor.submit(function, *args))
        except BrokenProcessPool:
            if self.executor is executor:  # the first caller to notice restarts it
                self.restart()
            raise Overloaded("a localization worker crashed and is restarting: retry later",
                             retry_after_s=self.retry_after_s) from None


@dataclass(frozen=True)
class ProcessLauncher:
    """Workers as local processes (the default backend)."""

    retry_after_s: int = 1

    def open(self, workers: int) -> None:
        """Nothing to prepare."""

    def shard(self, factory: BackendFactory, args: tuple, index: int) -> WorkerShard:
        """A single-process executor."""
        return WorkerShard(factory, args, retry_after_s=self.retry_after_s)

    def close(self) -> None:
        """Nothing to release."""


@dataclass
class LocalizationPool:
    """The master's handle on the localization workers.

    Arguments:
        factory: picklable callable building a :class:`FrameBackend` inside a worker.
        args: its arguments (e.g. the map directory).
        workers: number of workers.
        queue_per_worker: frames waiting or running per worker before :class:`Overloaded`.
        budget_s: a frame that would wait for a busy worker and whose expected answer time (frames ahead of it
            and itself, at the worker's mean frame time) is above this is refused with :class:`Overloaded`
            instead of waiting (an idle worker always takes a frame, however slow its frames are).
        retry_after_s: what an overloaded client is told to wait.
        pinned: a client's frames go to its own worker; False: to the worker with the fewest frames in
            flight (frames then need their prior to be tracked rather than relocalized).
        launcher: where the workers run; default local processes.
    """

    factory: BackendFactory
    args: tuple = ()
    workers: int = 2
    queue_per_worker: int = 4
    budget_s: float = FRAME_BUDGET_S
    retry_after_s: int = 1
    pinned: bool = True
    launcher: Launcher | None = None
    shards: list[Shard] = field(default_factory=list)
    frame_s: list[float] = field(default_factory=list)

    async def start(self) -> list[int]:
        """Start every worker and wait until each has loaded its backend; returns their pids."""
        self.launcher = self.launcher or ProcessLauncher(retry_after_s=self.retry_after_s)
        self.launcher.open(self.workers)
        self.shards = [self.launcher.shard(self.factory, self.args, i) for i in range(self.workers)]
        for shard in self.shards:
            shard.start()
        pids = list(await asyncio.gather(*(s.call(worker_ready) for s in self.shards)))
        for shard, pid in zip(self.shards, pids):
            shard.pid = pid
        self.frame_s = [0.0] * len(self.shards)
        return pids

    def worker_states(self) -> list[dict]:
        """Each worker's pid (None while unknown) and whether it is alive."""
        return [{"pid": s.pid or None, "alive": s.alive()} for s in self.shards]

    async def watch(self, period_s: float = WATCH_PERIOD_S) -> None:
        """Check every worker every ``period_s`` (runs until cancelled)."""
        while True:
            await asyncio.gather(*(shard.check() for shard in self.shards))
            await asyncio.sleep(period_s)

    def note_frame(self, index: int, seconds: float) -> None:
        """Worker ``index`` took ``seconds`` for a frame (exponential mean, weight ``FRAME_TIME_WEIGHT``; the
        first sets it)."""
        mean = self.frame_s[index]
        self.frame_s[index] = seconds if mean == 0.0 else mean + FRAME_TIME_WEIGHT * (seconds - mean)

    def stop(self) -> None:
        """Stop every worker."""
        for shard in self.shards:
            shard.stop()
        if self.launcher is not None:
            self.launcher.close()

    def queue_depths(self) -> list[int]:
        """Frames waiting or running, per worker."""
        return [s.depth for s in self.shards]

    def shard_for(self, worker: int) -> tuple[int, Shard]:
        """The worker a client's frame goes to: its own when pinned, else the least busy one."""
        index = worker % len(self.shards) if self.pinned else min(range(len(self.shards)),
                                                                   key=lambda i: self.shards[i].depth)
        return index, self.shards[index]

    def mean_frame_s(self, worker: int) -> float:
        """The running mean frame time of the worker a client's next frame would go to (0 before its first)."""
        return self.frame_s[self.shard_for(worker)[0]] if self.frame_s else 0.0

    async def localize(self, job: FrameJob, *, worker: int, waited_s: float = 0.0) -> FrameOutcome:
        """Run a frame on its worker; Overloaded when that worker's queue is full or the frame, after
        ``waited_s`` already spent waiting, would be answered later than ``budget_s``."""
        index, shard = self.shard_for(worker)
        late = shard.depth > 0 and waited_s + (shard.depth + 1) * self.frame_s[index] > self.budget_s
        if shard.depth >= self.queue_per_worker or late:
            raise Overloaded(f"localization worker {index} is busy ({shard.depth} frames queued, "
                             f"{self.frame_s[index]:.2f} s each): retry later", retry_after_s=self.retry_after_s)
        shard.depth += 1
        try:
            outcome = await shard.call(run_frame_job, job)
        finally:
            shard.depth -= 1
        self.note_frame(index, outcome.worker_seconds)
        return outcome

    async def forget(self, client_id: str, *, worker: int) -> None:
        """Tell a client's worker (every worker when not pinned) to drop its state."""
        shards = [self.shards[worker % len(self.shards)]] if self.pinned else self.shards
        for shard in shards:
            with contextlib.suppress(Overloaded):  # a restarting worker has no state to drop
                await shard.call(forget_client, client_id)
