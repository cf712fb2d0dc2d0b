"""The dashboard in headless chromium while clients stream: markers, routes, exits, density drawn."""

from __future__ import annotations

import threading

import httpx
import pytest

from evac.core.cache import cache_dir
from evac.floorplan.bundled import path as bundled_path
from evac.server.config import ServerConfig
from evac.harness.crowd import pose_walks
from evac.server.launch import BackgroundServer, build_service
from evac.harness.replay import ReplayConfig, replay
from evac.harness.screenshot import BrowserError, chromium_path, dashboard_screenshot
from server_oracle import OPERATOR, TEST_KEYS, keys_path

CLIENTS = 12


def test_dashboard_draws_every_streaming_client_with_its_route():
    pytest.importorskip("playwright")
    try:
        chromium_path()
    except BrowserError as err:
        pytest.skip(str(err))
    school = bundled_path("school")
    walks = pose_walks(school, count=4, seed=21)
    with BackgroundServer(build_service(ServerConfig(floorplan=school, keys_file=keys_path()))) as url:
        assert httpx.post(f"{url}/v1/hazards", json={"exit": "C"}, headers=OPERATOR).status_code == 201
        reports = []
        streaming = threading.Thread(target=lambda: reports.append(replay(ReplayConfig(
            server=url, footage=walks, clients=CLIENTS, rate_hz=2, mode="poses", seconds=12.0,
            enrolment_key=TEST_KEYS.enrolment))))
        streaming.start()
        try:
            shot = cache_dir("server") / "dashboard-test.png"
            state = dashboard_screenshot(url, shot, operator_key=TEST_KEYS.operator, min_clients=CLIENTS, timeout_s=30)
        finally:
            streaming.join()
    assert state["clientsDrawn"] == CLIENTS and state["canvasMarkers"] == CLIENTS
    assert state["routesDrawn"] == CLIENTS
    assert state["exitsDrawn"] == 5 and state["hazardsDrawn"] == 1 and state["lastError"] is None
    assigned, out = zip(*[map(int, line.split()[-2:]) for line in state["exitTable"].splitlines()[1:]])
    assert sum(assigned) == CLIENTS and sum(out) == 0  # the walks never enter an exit
    assert shot.stat().st_size > 20_000
    assert reports and reports[0]["errors_total"] == 0
