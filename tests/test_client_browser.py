"""The phone-browser client in headless Chromium, its camera a rendered walk of the small floor, against a
real ``evac serve`` with the floor's sample map: localized frames against ground truth, the server's route
drawn, "not connected" once the server is gone, a screenshot; and the page over HTTPS and WSS."""

from __future__ import annotations

import base64
import contextlib
import json
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from evac.core.cache import cache_dir
from evac.harness.footage import load_recording, write_y4m
from evac.harness.screenshot import CHROMIUM_ARGS, BrowserError, chromium_path
from evac.server.config import ServerConfig
from evac.server.launch import ServerProcess
from server_oracle import OPERATOR, TEST_KEYS, keys_path

WALK_FPS = 5
WALK_SECONDS = 15.0
STREAM_SECONDS = 10.0
"""The page is measured after streaming this long, well within the walk: Chromium's fake camera loops."""
TOLERANCE_M = 0.25
MIN_WITHIN = 0.9
"""Share of the sent frames localized within TOLERANCE_M (the issue's target)."""
THUMB = (80, 60)
PAGE_OPTIONS = "fov=65&autostart=1&log=1"
"""The rendered camera's 65 degree field of view; start streaming at once; keep the sent JPEGs."""
QR_WAIT_S = 10.0
"""Longest wait for the dashboard's enrolment QR code to read."""


@dataclass(frozen=True)
class CameraWalk:
    """The fake camera's video, the map it is localized on, and its ground truth.

    Attributes:
        map_dir: the small floor's sample map bundle.
        video: the walk as a YUV4MPEG2 file.
        thumbnails: THUMB-sized grey thumbnails of the walk's frames (to find which one a JPEG shows).
        truth: camera-to-floorplan 4x4 poses of the walk's frames.
    """

    map_dir: Path
    video: Path
    thumbnails: np.ndarray
    truth: np.ndarray


def thumbnail(grey: np.ndarray) -> np.ndarray:
    return cv2.resize(grey, THUMB, interpolation=cv2.INTER_AREA).astype(np.float32)


def walk_frame_of(jpeg: bytes, thumbnails: np.ndarray) -> int:
    """The walk frame a sent JPEG shows: the one it differs least from."""
    grey = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    return int(np.abs(thumbnails - thumbnail(grey)).mean(axis=(1, 2)).argmin())


@pytest.fixture(scope="module")
def camera_walk(small_yaml, tmp_path_factory) -> CameraWalk:
    """The demo's sample map and the query walk (both cached), the walk written as a video."""
    from evac.harness.samplemap import sample_map
    from evac.synth.footage import cached_walk

    map_dir = sample_map(small_yaml, fps=2.5, progress=False)
    walk = cached_walk(small_yaml, walk="query", seconds=WALK_SECONDS, fps=WALK_FPS, seed=100, progress=False)
    recording = load_recording(walk, with_frames=True)
    video = write_y4m(recording, tmp_path_factory.mktemp("walk") / "walk.y4m", fps=WALK_FPS)
    thumbnails = np.stack([thumbnail(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in recording.footage.images])
    return CameraWalk(map_dir=map_dir, video=video, thumbnails=thumbnails, truth=recording.groundtruth.poses)


@contextlib.contextmanager
def browser(video: Path, *args: str, **options) -> Iterator:
    """A headless Chromium context whose camera plays ``video`` (skips without playwright or Chromium)."""
    playwright_api = pytest.importorskip("playwright.sync_api")
    try:
        chromium = chromium_path()
    except BrowserError as err:
        pytest.skip(str(err))
    camera = ["--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
              f"--use-file-for-fake-video-capture={video}"]
    with tempfile.TemporaryDirectory(prefix="evac-browser-") as profile, playwright_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(profile, executable_path=chromium, headless=True,
                                                        args=CHROMIUM_ARGS + camera + list(args),
                                                        viewport={"width": 460, "height": 820}, **options)
        try:
            yield context
        finally:
            context.close()


def read_qr(grey: np.ndarray) -> str:
    """The text of a QR code in a grey image ('' when unread). The dashboard draws the code at 132 px, a
    fractional module size: on 1,000 client links that differ only in the server's port, drawn so, OpenCV's
    classic detector missed 35 (a CI run's port among them) and its ArUco-based one none, so both are tried."""
    for detector in (cv2.QRCodeDetector(), cv2.QRCodeDetectorAruco()):
        text = detector.detectAndDecode(grey)[0]
        if text:
            return text
    return ""


def enrolment_link(page, url: str) -> str:
    """The client link the dashboard's QR code holds, the dashboard opened with an enrolment key."""
    page.goto(f"{url}/#key={TEST_KEYS.enrolment}")
    page.wait_for_function("document.getElementById('client-qr').complete && "
                           "document.getElementById('client-qr').naturalWidth > 0")
    deadline = time.monotonic() + QR_WAIT_S
    while True:  # the code may still be redrawn for the key just after it first loads
        shot = page.locator("#client-qr").screenshot()
        grey = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_GRAYSCALE)
        link = read_qr(cv2.copyMakeBorder(grey, 16, 16, 16, 16, cv2.BORDER_CONSTANT, value=255))
        if link or time.monotonic() > deadline:
            assert link, f"no readable QR code on the dashboard within {QR_WAIT_S:.0f} s"
            return link
        page.wait_for_timeout(200)


def page_log(page) -> dict:
    return page.evaluate("({...window.evacClient})")


def routes_seen(page) -> dict:
    """The page's reply count, drawn route and last reply's route (not its JPEGs: quick to read)."""
    return page.evaluate("({replies: window.evacClient.replies.length, drawnRoute: window.evacClient.drawnRoute, "
                         "replied: window.evacClient.replies.at(-1).waypoints})")


def drawn_and_served_routes(page, url: str) -> tuple[list, list, list]:
    """The drawn route, the last reply's and the server's record of the device's route (``/v1/state``), read
    while no reply arrives between."""
    with httpx.Client(base_url=url, timeout=10, headers=OPERATOR) as http:
        for _ in range(50):
            before = routes_seen(page)
            state = http.get("/v1/state").json()
            after = routes_seen(page)
            if before["replies"] == after["replies"] and after["drawnRoute"]:
                client = next(c for c in state["clients"] if c["name"] == "browser")
                return after["drawnRoute"], after["replied"], client["waypoints"]
            page.wait_for_timeout(20)
    raise AssertionError("the page never held a drawn route long enough to compare")


def answered(page, sent: int) -> list[dict]:
    """The page's replies to its first ``sent`` frames, once the last of them is answered."""
    page.wait_for_function(f"window.evacClient.replies.some(r => r.seq === {sent - 1})", timeout=10_000)
    return [r for r in page_log(page)["replies"] if r["seq"] < sent]


def figures_of(frames: list[dict], replies: list[dict], camera: CameraWalk) -> dict:
    """Frames sent, localized, within TOLERANCE_M of the truth of the walk frame each JPEG shows, latency."""
    shown = {f["seq"]: walk_frame_of(base64.b64decode(f["jpeg"]), camera.thumbnails) for f in frames}
    errors = {r["seq"]: float(np.linalg.norm(np.subtract(r["position"], camera.truth[shown[r["seq"]]][:3, 3])))
              for r in replies if r["success"]}
    within = sum(e < TOLERANCE_M for e in errors.values())
    latencies = np.array([r["latency_ms"] for r in replies])
    return {"frames_sent": len(frames), "replies": len(replies), "localized": len(errors),
            "localized_within_0.25m": within, "fraction_within": round(within / len(frames), 3),
            "median_error_m": round(float(np.median(list(errors.values()))), 3) if errors else None,
            "latency_ms_p50": round(float(np.percentile(latencies, 50)), 1),
            "latency_ms_p95": round(float(np.percentile(latencies, 95)), 1),
            "walk_frames_seen": len(set(shown.values())),
            "misses": [{"walk_frame": shown[s], "error_m": None if s not in errors else round(errors[s], 3)}
                       for s in sorted(shown) if errors.get(s, np.inf) >= TOLERANCE_M]}


@pytest.mark.slow
def test_the_browser_client_localizes_the_walk_and_draws_the_servers_route(small_yaml, camera_walk, tmp_path):
    server = ServerProcess(ServerConfig(floorplan=small_yaml, map_dir=camera_walk.map_dir, workers=1,
                                        keys_file=keys_path()), log=tmp_path / "server.log")
    with browser(camera_walk.video) as context:
        page = context.new_page()
        registrations = []
        page.on("request", lambda r: registrations.append(r.headers.get("authorization"))
                if r.url.endswith("/v1/clients") else None)
        with server as url:
            link = enrolment_link(page, url)
            base, _, fragment = link.partition("#")
            page.goto(f"{base}?{PAGE_OPTIONS}&name=browser#{fragment}")
            page.wait_for_function("window.evacClient.sent > 0", timeout=60_000)
            page.wait_for_timeout(STREAM_SECONDS * 1000)
            frames = page_log(page)["frames"]
            drawn, replied, served = drawn_and_served_routes(page, url)
            page.wait_for_function("window.evacClient.state === 'localized'", timeout=10_000)
            shot = cache_dir("server") / "client-test.png"
            page.screenshot(path=str(shot))
            replies = answered(page, len(frames))
            throttled = page_log(page)["throttled"]
        page.wait_for_function("window.evacClient.state === 'not-connected'", timeout=20_000)
        gone = page_log(page)
        status = page.inner_text("#status")
        current = page.get_attribute("#map", "data-route-current")

    figures = {**figures_of(frames, replies, camera_walk), "throttled": throttled}
    (cache_dir("server") / "client-test.json").write_text(json.dumps(figures, indent=1))
    print(json.dumps(figures))
    assert link == f"{url}/client#key={TEST_KEYS.enrolment}"  # the page enrolled from the dashboard's QR code,
    assert registrations[0] == f"Bearer {TEST_KEYS.enrolment}"  # with its key
    assert len(frames) >= 10 and len(replies) == len(frames)  # one frame in flight: every frame is answered
    assert figures["localized_within_0.25m"] >= MIN_WITHIN * len(frames), figures
    assert drawn == replied  # the page draws the route the server sent, as sent
    np.testing.assert_allclose(drawn[1:], served[1:], atol=1e-3)  # the server's own record of it
    assert np.linalg.norm(np.subtract(drawn[0], served[0])) <= 0.25  # it starts at the grid cell's centre
    assert gone["state"] == "not-connected" and "Not connected" in status and current == "false"
    assert gone["drawnRoute"] is None


@pytest.mark.slow
def test_the_browser_client_localizes_over_https_and_wss(small_yaml, camera_walk, tmp_path):
    from test_server_tls import self_signed

    certfile, keyfile = self_signed(tmp_path)
    server = ServerProcess(ServerConfig(floorplan=small_yaml, map_dir=camera_walk.map_dir, workers=1,
                                        keys_file=keys_path(), certfile=certfile, keyfile=keyfile),
                           log=tmp_path / "server.log")
    with browser(camera_walk.video, "--ignore-certificate-errors") as context, server as url:
        page = context.new_page()
        sockets = []
        page.on("websocket", lambda ws: sockets.append(ws.url))
        page.goto(f"{url}/client?{PAGE_OPTIONS}&name=tls#key={TEST_KEYS.enrolment}")
        page.wait_for_function("window.evacClient.replies.some(r => r.success)", timeout=60_000)
        secure = page.evaluate("window.isSecureContext")
        frames = page_log(page)["frames"]
        replies = answered(page, len(frames))

    figures = figures_of(frames, replies, camera_walk)
    print(json.dumps({"https": True, **figures}))
    assert url.startswith("https://") and secure
    assert sockets and all(s.startswith("wss://127.0.0.1") for s in sockets)
    assert figures["localized_within_0.25m"] >= 1, figures
