"""``evac replay``: N simulated headsets stream recorded walks to a server at once.

Each headset registers, then sends one message every 1/rate seconds (frames or poses of its walk,
played in real time from its own starting point), and times every answer. Over the WebSocket the
sending never waits for answers (the server's latest-frame-wins policy answers stale frames as
``dropped``); over HTTP each headset sends its next request when the previous one is answered or
its next slot comes, whichever is later.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import msgpack
import numpy as np
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, WebSocketException

from evac.core.errors import EvacError
from evac.core.trajectory import quaternion_xyzw
from evac.harness.footage import Recording, load_recording
from evac.harness.http1 import Answer, Http1Connection, HttpError, multipart
from evac.server.auth import bearer_headers
from evac.server.metrics import probe_loop_lag

DRAIN_TIMEOUT_S = 10.0
HTTP_TIMEOUT_S = 10.0
"""An HTTP request unanswered this long counts as a timeout error."""
MULTIPART_BOUNDARY = "evac-replay-7d1f0c3a9b"
ENROL_ATTEMPTS = 10
"""Enrolment attempts of a headset whose enrolment is refused for overload."""
RSS_SAMPLE_S = 10.0
CONTROL_CONNECTIONS = 8
"""HTTP connections for registration and metrics when the headsets stream over their own WebSockets."""
GOLDEN = 0.6180339887498949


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
        enrolment_key: the server's enrolment key (``keys.json``), sent when the headsets enrol.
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

    @property
    def messages(self) -> int:
        """Messages each headset sends."""
        return int(self.seconds * self.rate_hz)


@dataclass
class HeadsetStats:
    """What one headset saw."""

    sent: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    answer_latencies_ms: list[float] = field(default_factory=list)
    answers: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)
    refusals: Counter = field(default_factory=Counter)
    localized: int = 0
    exits: list[str] = field(default_factory=list)

    def record(self, answer: dict, latency_s: float) -> None:
        """One answer (a reply, or dropped / throttle / error); ``latencies_ms`` has the replies',
        ``answer_latencies_ms`` every answer's."""
        kind = answer.get("type", "reply")
        self.answers[kind] += 1
        self.answer_latencies_ms.append(latency_s * 1000.0)
        if kind == "error":
            self.errors[str(answer.get("status"))] += 1
        if kind != "reply":
            return
        self.latencies_ms.append(latency_s * 1000.0)
        self.localized += bool(answer.get("success"))
        route = answer.get("route")
        if route and (not self.exits or self.exits[-1] != route["exit"]):
            self.exits.append(route["exit"])

    @property
    def route_changes(self) -> int:
        """Times the assigned exit changed."""
        return max(len(self.exits) - 1, 0)


def frame_message(recording: Recording, index: int) -> dict:
    """Fields of a frame upload (the image as recorded, intrinsics, timestamp, the device's own pose)."""
    stamp, _, device = recording.poses_at(index)
    camera = recording.camera
    message = {"image": recording.image_bytes(index), "fx": camera.fx, "fy": camera.fy, "cx": camera.cx,
               "cy": camera.cy, "timestamp": stamp}
    if camera.has_distortion:
        message["dist"] = [float(v) for v in camera.dist]
    if device is not None:
        message["device_pose"] = [float(v) for v in (*device[:3, 3], *quaternion_xyzw(device))]
    return message


def pose_message(recording: Recording, index: int) -> dict:
    """Fields of a pose report in the floorplan frame."""
    stamp, pose, _ = recording.poses_at(index)
    return {"timestamp": stamp, "position": [float(v) for v in pose[:3, 3]],
            "orientation": [float(v) for v in quaternion_xyzw(pose)], "frame": "floorplan"}


@dataclass
class MessageBook:
    """The messages of every sample of the recordings, built once when first needed and shared by all
    headsets (so the replay's own CPU goes to sending and timing, not to building messages)."""

    mode: str
    built: dict[tuple[Path, int], dict] = field(default_factory=dict)
    requests: dict[tuple[Path, int], tuple[str, bytes, str]] = field(default_factory=dict)

    def message(self, recording: Recording, index: int) -> dict:
        """The fields of sample ``index`` of a recording (read-only)."""
        key = (recording.path, index)
        message = self.built.get(key)
        if message is None:
            build = frame_message if self.mode == "frames" else pose_message
            message = self.built[key] = build(recording, index)
        return message

    def request(self, recording: Recording, index: int) -> tuple[str, bytes, str]:
        """The HTTP request (path, body, Content-Type) of sample ``index`` of a recording."""
        key = (recording.path, index)
        if key not in self.requests:
            self.requests[key] = http_request(self.mode, self.message(recording, index))
        return self.requests[key]


@dataclass
class Headset:
    """One simulated device: its walk, where in the walk it starts, its name and token (once registered),
    its messages and its statistics."""

    recording: Recording
    offset_s: float
    name: str
    token: str = ""
    messages: list[dict] = field(default_factory=list)
    requests: list[tuple[str, bytes, str]] = field(default_factory=list)
    stats: HeadsetStats = field(default_factory=HeadsetStats)

    def prepare(self, book: MessageBook, *, count: int, rate_hz: float) -> None:
        """Look up the fields (and HTTP requests) of its ``count`` messages (one per ``1 / rate_hz`` of its walk)
        before streaming."""
        indices = [self.recording.index_at(self.offset_s + k / rate_hz) for k in range(count)]
        self.messages = [book.message(self.recording, index) for index in indices]
        self.requests = [book.request(self.recording, index) for index in indices]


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


async def stream_ws(headset: Headset, config: ReplayConfig, line: StartLine, phase_s: float,
                    http: httpx.AsyncClient) -> None:
    """Register, connect at once and stream one headset over the WebSocket; a refused or lost connection
    ends it and counts as an error."""
    url = config.server.replace("http", "ws", 1).rstrip("/") + "/v1/stream"
    headset.token = await register(http, headset.name, config.enrolment_key)
    arrived = False
    try:
        async with connect(url, additional_headers={"Authorization": f"Bearer {headset.token}"}, compression=None,
                           max_size=2**24, open_timeout=60) as websocket:
            arrived = True
            start = await line.wait()
            await stream_ws_session(headset, config, websocket, start + phase_s)
    except (WebSocketException, OSError, asyncio.TimeoutError) as err:
        headset.stats.errors[f"connection: {type(err).__name__}"] += 1
        if not arrived:
            await line.wait()


async def stream_ws_session(headset: Headset, config: ReplayConfig, websocket, start: float) -> None:
    """Send on schedule from ``start``; a reader task matches answers to messages by ``seq``."""
    loop = asyncio.get_running_loop()
    sent_at: dict[int, float] = {}

    async def read_answers() -> None:
        with contextlib.suppress(ConnectionClosed):
            async for data in websocket:
                answer = msgpack.unpackb(data, raw=False)
                sent = sent_at.pop(answer.get("seq"), None)
                if sent is not None:
                    headset.stats.record(answer, time.perf_counter() - sent)

    reader = asyncio.create_task(read_answers())
    kind = "frame" if config.mode == "frames" else "pose"
    try:
        for k in range(config.messages):
            await asyncio.sleep(max(0.0, start + k / config.rate_hz - loop.time()))
            message = {"type": kind, "seq": k, **headset.messages[k]}
            sent_at[k] = time.perf_counter()
            await websocket.send(msgpack.packb(message, use_bin_type=True))
            headset.stats.sent += 1
        deadline = loop.time() + DRAIN_TIMEOUT_S
        while sent_at and not reader.done() and loop.time() < deadline:
            await asyncio.sleep(0.05)
    finally:
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await reader


async def stream_http(headset: Headset, config: ReplayConfig, line: StartLine, phase_s: float,
                      http: httpx.AsyncClient) -> None:
    """Register, then POST one message per slot on the headset's own connection (never two at once).

    A refusal (429/503) must carry ``Retry-After`` (else it counts as an error); the headset then skips
    the slots until it has passed, as a well-behaved device does. A failed connection counts as an error
    and the next slot opens a new one.
    """
    loop = asyncio.get_running_loop()
    headset.token = await register(http, headset.name, config.enrolment_key)
    headers = {"Authorization": f"Bearer {headset.token}"}
    connection = Http1Connection(config.server)
    try:
        await connection.connect()  # before the start: a device keeps its connection
    except HttpError as err:
        headset.stats.errors[f"connection: {err}"[:60]] += 1
    start = await line.wait() + phase_s
    k = 0
    try:
        while k < config.messages:
            await asyncio.sleep(max(0.0, start + k / config.rate_hz - loop.time()))
            path, body, content_type = headset.requests[k]
            sent = time.perf_counter()
            headset.stats.sent += 1
            try:
                response = await connection.request("POST", path, headers={**headers, "Content-Type": content_type},
                                                     body=body, timeout_s=HTTP_TIMEOUT_S)
            except HttpError as err:
                headset.stats.record({"type": "error", "status": f"connection: {err}"[:60]}, time.perf_counter() - sent)
                k += 1
                continue
            wait_s = record_http_answer(headset.stats, response, time.perf_counter() - sent)
            resume = loop.time() + wait_s if wait_s else 0.0
            k = max(k + 1, int(np.ceil((max(loop.time(), resume) - start) * config.rate_hz - 1e-9)))
    finally:
        connection.close()


def record_http_answer(stats: HeadsetStats, response: Answer, latency_s: float) -> float:
    """Count one HTTP answer; the seconds to wait before the next request (a refusal's Retry-After)."""
    if response.status == 200:
        stats.record(json.loads(response.body), latency_s)
        return 0.0
    if response.status in (429, 503):
        retry_after = response.headers.get("retry-after", "")
        if not retry_after.isdigit():
            stats.record({"type": "error", "status": f"{response.status} without Retry-After"}, latency_s)
            return 0.0
        stats.record({"type": "throttle", "status": response.status}, latency_s)
        stats.refusals[response.status] += 1
        return float(retry_after)
    stats.record({"type": "error", "status": response.status}, latency_s)
    return 0.0


def http_request(mode: str, message: dict) -> tuple[str, bytes, str]:
    """Path, body and Content-Type of one frame (multipart) or pose (JSON) upload."""
    if mode == "frames":
        form = {key: ",".join(map(str, v)) if isinstance(v, list) else str(v) for key, v in message.items()
                if key != "image"}
        body, content_type = multipart(form, {"image": ("frame.jpg", message["image"], "image/jpeg")},
                                       boundary=MULTIPART_BOUNDARY)
        return "/v1/frames", body, content_type
    return "/v1/poses", json.dumps(message, separators=(",", ":")).encode(), "application/json"


async def register(http: httpx.AsyncClient, name: str, enrolment_key: str | None) -> str:
    """Enrol one headset with the enrolment key (waiting out refusals' Retry-After); its token."""
    headers = bearer_headers(enrolment_key) if enrolment_key else {}
    for _ in range(ENROL_ATTEMPTS):
        response = await http.post("/v1/clients", json={"name": name}, headers=headers)
        if response.status_code not in (429, 503) or not response.headers.get("retry-after", "").isdigit():
            break
        await asyncio.sleep(float(response.headers["retry-after"]))
    if response.status_code != 200:
        raise ReplayError(f"registration refused: HTTP {response.status_code} {response.text[:200]}")
    return response.json()["token"]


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
        headsets = [Headset(recording=recordings[i % len(recordings)], name=f"{config.name} {i}",
                            offset_s=(i * GOLDEN % 1.0) * recordings[i % len(recordings)].duration_s)
                    for i in range(config.clients)]
        book = MessageBook(mode=config.mode)
        for headset in headsets:
            headset.prepare(book, count=config.messages, rate_hz=config.rate_hz)
        try:
            rss = {"start": await server_rss_mb(http), "samples": []}
            line = StartLine(expected=len(headsets))
            phases = [(i * GOLDEN % 1.0) / config.rate_hz for i in range(len(headsets))]
            stream = stream_ws if config.transport == "ws" else stream_http
            cpu = CpuWindow()
            watchers = [asyncio.create_task(sample_rss(http, rss["samples"], line)),
                        asyncio.create_task(cpu.watch(http, line))]
            await asyncio.gather(*(stream(h, config, line, p, http) for h, p in zip(headsets, phases)))
        except httpx.HTTPError as err:
            raise ReplayError(f"cannot reach the server at {config.server}: {err}") from None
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
    every = np.concatenate([s.answer_latencies_ms for s in stats]) if stats else np.zeros(0)
    refusals = sum((s.refusals for s in stats), Counter())
    answers = sum((s.answers for s in stats), Counter())
    errors = sum((s.errors for s in stats), Counter())
    replies = answers["reply"]
    changes = np.array([s.route_changes for s in stats]) if stats else np.zeros(1)
    percentile = lambda q, values=latencies: round(float(np.percentile(values, q)), 2) if len(values) else None
    sent = sum(s.sent for s in stats)
    return {
        "mode": config.mode, "transport": config.transport, "clients": config.clients, "rate_hz": config.rate_hz,
        "seconds": round(elapsed_s, 2), "sent": sent, "replies": replies,
        "throughput_per_s": round(replies / elapsed_s, 2) if elapsed_s > 0 else 0.0,
        "latency_ms": {"p50": percentile(50), "p95": percentile(95), "p99": percentile(99),
                       "max": round(float(latencies.max()), 2) if len(latencies) else None},
        "answer_latency_ms": {"p50": percentile(50, every), "p99": percentile(99, every),
                              "max": round(float(every.max()), 2) if len(every) else None},
        "refused": {str(status): n for status, n in sorted(refusals.items())},
        "localized_fraction": round(sum(s.localized for s in stats) / replies, 4) if replies else 0.0,
        "dropped": answers["dropped"], "throttled": answers["throttle"],
        "unanswered": sent - int(sum(answers.values())),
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
