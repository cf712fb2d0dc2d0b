"""The server part of ``evac demo``: the sample map, the server, headsets streaming camera frames and a
crowd streaming poses at once; their routes and latency, a dashboard screenshot and a density PNG.

When no map can be built or loaded (mapping or localizer unavailable, or a build error), the demo runs
the pose-only part and says why the frames were skipped.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import httpx

from evac.core.errors import EvacError
from evac.floorplan.bundled import path as bundled_path
from evac.server.config import ServerConfig
from evac.harness.crowd import pose_walks
from evac.core.keys import bearer_headers
from evac.server.launch import ServerProcess
from evac.harness.replay import ReplayConfig, replay
from evac.harness.screenshot import BrowserError, dashboard_screenshot

CLIENT_TTL_S = 120.0
"""Clients stay listed until the end of the demo, so its summary shows everyone's last route."""
QUERY_FPS = 5.0
"""Frame rate of the headsets' recorded walks (they send a subset of these frames)."""


@dataclass(frozen=True, kw_only=True)
class ServerDemoConfig:
    """What the server demo runs.

    Attributes:
        floor: bundled floorplan.
        out: output folder.
        headsets: devices streaming camera frames.
        crowd: devices streaming poses.
        seconds: streaming time.
        frame_rate_hz: frames per second per headset.
        pose_rate_hz: poses per second per crowd member.
        workers: localization workers.
        map_seconds: length of the mapping walk the sample map is built from (None: the whole tour,
            which the localizer needs: a shorter walk leaves corridors mapped one way only).
        map_fps: frame rate of that walk.
        progress: progress bars while the sample map and the walks are made (``evac demo --quiet``: none).
    """

    floor: str = "small"
    out: Path = Path("out/demo")
    headsets: int = 3
    crowd: int = 100
    seconds: float = 20.0
    frame_rate_hz: float = 5.0
    pose_rate_hz: float = 5.0
    workers: int = 2
    map_seconds: float | None = None
    map_fps: float = 2.5
    progress: bool = True


@dataclass
class FrameSources:
    """The map and the headsets' footage, or why frames are skipped."""

    map_dir: Path | None
    footage: list[Path]
    skipped: str | None = None


def frame_sources(floorplan_yaml: Path, config: ServerDemoConfig) -> FrameSources:
    """Build or reuse the sample map and render or reuse the headsets' query walks."""
    try:
        from evac.harness.samplemap import sample_map
        from evac.synth.footage import cached_walk

        map_dir = sample_map(floorplan_yaml, seconds=config.map_seconds, fps=config.map_fps,
                             progress=config.progress)
        footage = [cached_walk(floorplan_yaml, walk="query", seconds=config.seconds + 5.0, fps=QUERY_FPS,
                               seed=100 + i, progress=config.progress) for i in range(config.headsets)]
    except (EvacError, ImportError) as err:
        return FrameSources(map_dir=None, footage=[], skipped=f"{type(err).__name__}: {err}")
    return FrameSources(map_dir=map_dir, footage=footage)


def stream_in_background(config: ReplayConfig, results: dict, key: str) -> threading.Thread:
    """Run a replay in a thread; its report lands in ``results[key]`` (or the error message)."""
    def run() -> None:
        try:
            results[key] = replay(config)
        except EvacError as err:
            results[key] = {"failed": str(err)}

    thread = threading.Thread(target=run, name=f"replay-{key}")
    thread.start()
    return thread


def run_server_demo(config: ServerDemoConfig) -> dict:
    """Run the demo; prints as it goes and returns the replay reports and written files."""
    floorplan_yaml = bundled_path(config.floor)
    config.out.mkdir(parents=True, exist_ok=True)
    sources = frame_sources(floorplan_yaml, config)
    if sources.skipped:
        print(f"frames skipped: no sample map ({sources.skipped}); running the pose-only part")
    walks = pose_walks(floorplan_yaml, count=12)
    server = ServerProcess(ServerConfig(floorplan=floorplan_yaml, map_dir=sources.map_dir, workers=config.workers,
                                        client_ttl_s=CLIENT_TTL_S), log=config.out / "server.log")
    results: dict = {}
    with server as url:
        keys = server.keys
        print(f"server: {url}  (dashboard {url}/, API docs {url}/docs; keys in {server.state_dir}/keys.json)")
        threads = [stream_in_background(ReplayConfig(server=url, footage=walks, clients=config.crowd,
                                                     rate_hz=config.pose_rate_hz, mode="poses",
                                                     seconds=config.seconds, name="person",
                                                     enrolment_key=keys.enrolment), results, "poses")]
        if sources.map_dir is not None:
            threads.append(stream_in_background(ReplayConfig(server=url, footage=sources.footage,
                                                             clients=config.headsets, rate_hz=config.frame_rate_hz,
                                                             mode="frames", seconds=config.seconds, name="headset",
                                                             enrolment_key=keys.enrolment), results, "frames"))
        time.sleep(min(config.seconds / 2, 8.0))
        results["dashboard"] = take_screenshot(url, config.out / "dashboard.png", operator_key=keys.operator,
                                               min_clients=config.crowd // 2)
        for thread in threads:
            thread.join()
        with httpx.Client(base_url=url, timeout=30, headers=bearer_headers(keys.operator)) as http:
            (config.out / "density.png").write_bytes(http.get("/v1/density", params={"format": "png"}).content)
            state = http.get("/v1/state").json()
    print_summary(state, results, config)
    print(f"dashboard screenshot: {results['dashboard']}\ndensity heatmap:      {(config.out / 'density.png').resolve()}")
    return results


def take_screenshot(url: str, out_png: Path, *, operator_key: str, min_clients: int) -> str:
    """The screenshot's path, or why there is none."""
    try:
        state = dashboard_screenshot(url, out_png, operator_key=operator_key, min_clients=min_clients, timeout_s=30)
    except BrowserError as err:
        return f"skipped ({err})"
    return f"{out_png.resolve()} ({state['clientsDrawn']} clients drawn)"


def print_summary(state: dict, results: dict, config: ServerDemoConfig) -> None:
    """Routes of the headsets, exits of the crowd, latency of both."""
    headsets = [c for c in state["clients"] if c["name"].startswith("headset")]
    for client in sorted(headsets, key=lambda c: c["name"]):
        where = "not localized yet" if client["position"] is None else (
            f"at ({client['position'][0]:.1f}, {client['position'][1]:.1f}) -> exit {client['exit']}, "
            f"{len(client['waypoints'] or [])} waypoints, {client['route_changes']} route changes")
        print(f"  {client['name']}: {where}")
    crowd = Counter(c["exit"] for c in state["clients"] if c["name"].startswith("person"))
    print(f"  crowd of {config.crowd}: " + ", ".join(f"exit {e}: {n}" for e, n in sorted(crowd.items(), key=str)))
    for key, label in (("frames", "headset frames"), ("poses", "crowd poses")):
        report = results.get(key)
        if report is None:
            continue
        if "failed" in report:
            print(f"  {label}: failed ({report['failed']})")
            continue
        latency = report["latency_ms"]
        print(f"  {label}: {report['replies']} replies, {report['throughput_per_s']}/s, latency p50 {latency['p50']} "
              f"p95 {latency['p95']} p99 {latency['p99']} ms, localized {report['localized_fraction']:.1%}, "
              f"dropped {report['dropped']}, throttled {report['throttled']}, errors {report['errors_total']}")
