"""``evac replay``: N simulated headsets stream recorded walks to a server at once.

Each headset is an :class:`evac.client.AsyncClient`: it registers, then sends one message every 1/rate
seconds (frames or poses of its walk, played in real time from its own starting point), and times every
answer. Over the WebSocket the sending never waits for answers (unless ``max_frames_in_flight`` is set,
the server's latest-frame-wins policy answers stale frames as ``dropped``), and no frame goes while a
``throttle`` holds; over HTTP each headset sends its next request when the previous one is answered (and
any ``Retry-After`` has passed) or its next slot comes, whichever is later.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from evac.client import AsyncClient, ClientConfig, ClientError, Dropped, Refused, Reply, StreamCounts, Throttled
from evac.client import Answer, frame_message, pose_message
from evac.core.errors import EvacError
from evac.harness.footage import Recording, load_recording
from evac.server.metrics import probe_loop_lag

DRAIN_TIMEOUT_S = 10.0
RSS_SAMPLE_S = 10.0
CONTROL_CONNECTIONS = 8
"""HTTP connections for registration and metrics when the headsets stream over their own WebSockets."""
GOLDEN = 0.6180339887498949
CONNECT_ATTEMPTS = 3
"""Connection attempts of a headset before it gives up (a load generator fails fast)."""


class ReplayError(EvacError):
    """The replay cannot run (server unreachable, registration refused)."""


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """What to replay and how.

    Attributes:
        server: base URL.
        footage: footage directories; headsets take them in turn.
        clients: number of simulated headsets.
        rate_hz: messages per second per headset.
        mode: ``frames`` (camera frames with their device poses) or ``poses`` (floorplan-frame poses).
        transport: ``ws`` (``/v1/stream``) or ``http`` (one POST per message).
        seconds: how long to stream.
        name: headsets register as ``"<name> <i>"``.
        enrolment_key: the key headsets register with (None: the server asks for none).
        max_frames_in_flight: unanswered frames beyond which a streaming headset skips a frame (None: every
            frame is sent on schedule and the server's latest-frame-wins policy answers stale ones ``dropped``).
        prior: frames carry the headset's prior (its last pose reply, that frame's timestamp and device
            pose), so that any server replica can track them.
    """

    server: str
    footage: list[Path]
    clients: int = 1
    rate_hz: float = 5.0
    mode: str = "frames"
    transport: str = "ws"
    seconds: float = 10.0
    name: str = "replay"
    enrolment_key: str | None = None
    max_frames_in_flight: int | None = None
    prior: bool = True

    @property
    def messages(self) -> int:
        """Messages each headset sends."""
        return int(self.seconds * self.rate_hz)


@dataclass
class HeadsetStats:
    """What one headset saw."""

    sent: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    answers: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)
    localized: int = 0
    exits: list[str] = field(default_factory=list)
    counts: StreamCounts = field(default_factory=StreamCounts)

    def record(self, answer: Answer) -> None:
        """One answer (a reply, or dropped / throttle / error); latency counts for replies only."""
        kind = {Reply: "reply", Dropped: "dropped", Throttled: "throttle", Refused: "error"}[type(answer)]
        self.answers[kind] += 1
        if isinstance(answer, Refused):
            self.errors[str(answer.status)] += 1
        if not isinstance(answer, Reply):
            return
        if answer.latency_s is not None:
            self.latencies_ms.append(answer.latency_s * 1000.0)
        self.localized += answer.success
        if answer.route is not None and (not self.exits or self.exits[-1] != answer.route.exit):
            self.exits.append(answer.route.exit)

    @property
    def route_changes(self) -> int:
        """Times the assigned exit changed."""
        return max(len(self.exits) - 1, 0)


def recorded_frame(recording: Recording, index: int) -> dict:
    """The frame message of a recorded sample (the image as recorded, intrinsics, the device's own pose)."""
    stamp, _, device = recording.poses_at(index)
    return frame_message(recording.image_bytes(index), recording.camera, timestamp=stamp, device_pose=device)


def recorded_pose(recording: Recording, index: int) -> dict:
    """The pose message of a recorded sample, in the floorplan frame."""
    stamp, pose, _ = recording.poses_at(index)
    return pose_message(pose, timestamp=stamp)


@dataclass
class MessageBook:
    """The messages of every sample of the recordings, built once when first needed and shared by all
    headsets (so the replay's own CPU goes to sending and timing, not to building messages)."""

    mode: str
    built: dict[tuple[Path, int], dict] = field(default_factory=dict)

    def message(self, recording: Recording, index: int) -> dict:
        """The message of sample ``index`` of a recording (read-only)."""
        key = (recording.path, index)
        message = self.built.get(key)
        if message is None:
            build = recorded_frame if self.mode == "frames" else recorded_pose
            message = self.built[key] = build(recording, index)
        return message


@dataclass
class Headset:
    """One simulated device: its walk, where in the walk it starts, its client, its messages and statistics."""

    recording: Recording
    offset_s: float
    client: AsyncClient
    messages: list[dict] = field(default_factory=list)
    stats: HeadsetStats = field(default_factory=HeadsetStats)
    prior: dict = field(default_factory=dict)
    prior_index: int = -1

    def prepare(self, book: MessageBook, *, count: int, rate_hz: float) -> None:
        """Look up the fields of its ``count`` messages (one per ``1 / rate_hz`` of its walk) before streaming."""
        self.messages = [book.message(self.recording, self.recording.index_at(self.offset_s + k / rate_hz))
                         for k in range(count)]

    def remember(self, answer: Answer, k: int) -> None:
        """Keep a localized reply to message ``k`` as the prior of the next frames (unless a later one is kept)."""
        if not isinstance(answer, Reply) or answer.pose is None or k < self.prior_index:
            return
        self.prior_index = k
        self.prior = {"prior_pose": [*answer.pose.position, *answer.pose.orientation], "prior_ts": answer.frame_ts}
        device_pose = self.messages[k].get("device_pose")
        if device_pose is not None:
            self.prior["prior_device_pose"] = device_pose

    def message(self, k: int, *, prior: bool) -> dict:
        """Message ``k``, with the prior when asked for and known (and not from a later point of the walk,
        as after the walk wraps around)."""
        message = self.messages[k]
        if prior and self.prior and self.prior["prior_ts"] <= message["timestamp"]:
            return {**message, **self.prior}
        return message


@dataclass
class StartLine:
    """Holds every headset until all have connected, then gives them one common start time."""

    expected: int
    arrived: int = 0
    start: float = 0.0
    go: asyncio.Event = field(default_factory=asyncio.Event)

    async def wait(self) -> float:
        """Arrive and wait for the others; the start time (event-loop clock)."""
        self.arrived += 1
        if self.arrived >= self.expected:
            self.start = asyncio.get_running_loop().time() + 0.2
            self.go.set()
        await self.go.wait()
        return self.start


async def stream_ws(headset: Headset, config: ReplayConfig, line: StartLine, phase_s: float) -> None:
    """Connect and stream one headset over the WebSocket, sending on schedule from the common start; a
    connection that cannot be (re)opened ends it and counts as an error."""
    loop = asyncio.get_running_loop()
    index_of: dict[int, int] = {}  # the stream's seq -> message index

    def on_answer(answer: Answer) -> None:
        headset.stats.record(answer)
        if isinstance(answer, Reply) and answer.seq in index_of:
            headset.remember(answer, index_of.pop(answer.seq))

    stream = headset.client.stream(on_answer=on_answer)
    headset.stats.counts = stream.counts
    prior = config.prior and config.mode == "frames"
    arrived = False
    try:
        async with stream:
            arrived = True
            start = await line.wait() + phase_s
            for k in range(config.messages):
                await asyncio.sleep(max(0.0, start + k / config.rate_hz - loop.time()))
                seq = await stream.send(headset.message(k, prior=prior))
                if seq is not None:
                    headset.stats.sent += 1
                    index_of[seq] = k
            await stream.drain(DRAIN_TIMEOUT_S)
    except ClientError:
        headset.stats.errors["connection: ClientError"] += 1
        if not arrived:
            await line.wait()


async def stream_http(headset: Headset, config: ReplayConfig, line: StartLine, phase_s: float) -> None:
    """POST one message per slot (never two at once from one headset)."""
    loop = asyncio.get_running_loop()
    post = headset.client.post_frame if config.mode == "frames" else headset.client.post_pose
    start = await line.wait() + phase_s
    k = 0
    while k < config.messages:
        await asyncio.sleep(max(0.0, start + k / config.rate_hz - loop.time()))
        headset.stats.sent += 1
        try:
            answer = await post(headset.message(k, prior=config.prior and config.mode == "frames"))
        except ClientError:
            headset.stats.errors["connection: ClientError"] += 1
            return
        headset.stats.record(answer)
        headset.remember(answer, k)
        k = max(k + 1, int((loop.time() - start) * config.rate_hz))  # skip slots already missed


async def server_metric(http: httpx.AsyncClient, name: str) -> float | None:
    """One unlabelled value of the server's ``/metrics`` (None when it cannot be read)."""
    try:
        text = (await http.get("/metrics")).text
    except httpx.HTTPError:
        return None
    for line in text.splitlines():
        if line.startswith(f"{name} "):
            return float(line.split()[1])
    return None


async def server_rss_mb(http: httpx.AsyncClient) -> float | None:
    """Resident memory of the server's processes (None when it cannot be read)."""
    rss = await server_metric(http, "evac_rss_bytes")
    return None if rss is None else round(rss / 2**20, 1)


@dataclass
class CpuWindow:
    """CPU seconds of the server's master process and of this replay process while the headsets stream,
    and how late this process's event loop woke up meanwhile (a busy replay would inflate latencies)."""

    server_start: float | None = None
    client_start: float = 0.0
    lags_s: list[float] = field(default_factory=list)

    async def watch(self, http: httpx.AsyncClient, line: StartLine) -> None:
        """From the start: note both CPU clocks, then probe this loop's lag until cancelled."""
        await line.go.wait()
        self.server_start = await server_metric(http, "evac_master_cpu_seconds")
        self.client_start = time.process_time()
        await probe_loop_lag(self.lags_s.append)

    async def report(self, http: httpx.AsyncClient, *, messages: int) -> dict:
        """CPU milliseconds per message sent (server master, replay) and the replay loop's lag."""
        client_s = time.process_time() - self.client_start
        server_end = await server_metric(http, "evac_master_cpu_seconds")
        per_message = lambda seconds: round(1000.0 * seconds / messages, 4) if messages else None
        server_s = None if server_end is None or self.server_start is None else server_end - self.server_start
        lags = np.array(self.lags_s or [0.0]) * 1000.0
        return {"cpu_ms_per_message": {"server_master": None if server_s is None else per_message(server_s),
                                       "replay": per_message(client_s)},
                "replay_loop_lag_ms": {"p99": round(float(np.percentile(lags, 99)), 2),
                                       "max": round(float(lags.max()), 2)}}


async def run_replay(config: ReplayConfig) -> dict:
    """Register the headsets, stream, and summarise (see :func:`summarise`)."""
    recordings = [load_recording(p, with_frames=config.mode == "frames") for p in config.footage]
    connections = config.clients + 4 if config.transport == "http" else CONTROL_CONNECTIONS
    limits = httpx.Limits(max_connections=connections, max_keepalive_connections=connections)
    async with httpx.AsyncClient(base_url=config.server, limits=limits, timeout=30.0) as http:
        headsets = [Headset(recording=recordings[i % len(recordings)],
                            offset_s=(i * GOLDEN % 1.0) * recordings[i % len(recordings)].duration_s,
                            client=AsyncClient(ClientConfig(server=config.server, name=f"{config.name} {i}",
                                                            enrolment_key=config.enrolment_key,
                                                            attempts=CONNECT_ATTEMPTS,
                                                            max_frames_in_flight=config.max_frames_in_flight),
                                               http=http))
                    for i in range(config.clients)]
        book = MessageBook(mode=config.mode)
        for headset in headsets:
            headset.prepare(book, count=config.messages, rate_hz=config.rate_hz)
        try:
            rss = {"start": await server_rss_mb(http), "samples": []}
            await asyncio.gather(*(h.client.register() for h in headsets))
        except httpx.HTTPError as err:
            raise ReplayError(f"cannot reach the server at {config.server}: {err}") from None
        except ClientError as err:
            raise ReplayError(str(err)) from None
        line = StartLine(expected=len(headsets))
        phases = [(i * GOLDEN % 1.0) / config.rate_hz for i in range(len(headsets))]
        stream = stream_ws if config.transport == "ws" else stream_http
        cpu = CpuWindow()
        watchers = [asyncio.create_task(sample_rss(http, rss["samples"], line)),
                    asyncio.create_task(cpu.watch(http, line))]
        await asyncio.gather(*(stream(h, config, line, p) for h, p in zip(headsets, phases)))
        for watcher in watchers:
            watcher.cancel()
        elapsed = asyncio.get_running_loop().time() - line.start
        usage = await cpu.report(http, messages=sum(h.stats.sent for h in headsets))
        rss["end"] = await server_rss_mb(http)
    return {**summarise(config, [h.stats for h in headsets], elapsed_s=elapsed, rss_mb=rss), **usage}


async def sample_rss(http: httpx.AsyncClient, samples: list, line: StartLine) -> None:
    """Every ``RSS_SAMPLE_S`` of streaming, ``[seconds, MB]`` of the server's resident memory."""
    await line.go.wait()
    loop = asyncio.get_running_loop()
    while True:
        await asyncio.sleep(RSS_SAMPLE_S)
        samples.append([round(loop.time() - line.start, 1), await server_rss_mb(http)])


def summarise(config: ReplayConfig, stats: list[HeadsetStats], *, elapsed_s: float, rss_mb: dict) -> dict:
    """The replay report: latency percentiles, throughput, localized fraction, errors, route changes."""
    latencies = np.concatenate([s.latencies_ms for s in stats]) if stats else np.zeros(0)
    answers = sum((s.answers for s in stats), Counter())
    errors = sum((s.errors for s in stats), Counter())
    replies = answers["reply"]
    changes = np.array([s.route_changes for s in stats]) if stats else np.zeros(1)
    percentile = lambda q: round(float(np.percentile(latencies, q)), 2) if len(latencies) else None
    sent = sum(s.sent for s in stats)
    return {
        "mode": config.mode, "transport": config.transport, "clients": config.clients, "rate_hz": config.rate_hz,
        "seconds": round(elapsed_s, 2), "sent": sent, "replies": replies,
        "throughput_per_s": round(replies / elapsed_s, 2) if elapsed_s > 0 else 0.0,
        "latency_ms": {"p50": percentile(50), "p95": percentile(95), "p99": percentile(99),
                       "max": round(float(latencies.max()), 2) if len(latencies) else None},
        "localized_fraction": round(sum(s.localized for s in stats) / replies, 4) if replies else 0.0,
        "dropped": answers["dropped"], "throttled": answers["throttle"],
        "unanswered": sent - int(sum(answers.values())),
        "skipped": {"throttled": sum(s.counts.skipped_throttled for s in stats),
                    "in_flight": sum(s.counts.skipped_in_flight for s in stats),
                    "offline": sum(s.counts.skipped_offline for s in stats)},
        "reconnects": sum(s.counts.reconnects for s in stats),
        "errors": dict(errors), "errors_total": int(sum(errors.values())),
        "route_changes_per_client": {"mean": round(float(changes.mean()), 3), "max": int(changes.max()),
                                     "total": int(changes.sum())},
        "server_rss_mb": rss_mb,
    }


def replay(config: ReplayConfig) -> dict:
    """Run a replay to completion (uvloop when installed) and return its report."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(run_replay(config))
    return uvloop.run(run_replay(config))
