"""The master's request handling, shared by the HTTP endpoints and the WebSocket stream."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import time
from dataclasses import dataclass, field

import numpy as np

from evac import floorplan
from evac.core.errors import AlignmentError
from evac.floorplan.check import refuse_leaks
from evac.localize.alignment import DeviceFrameAlignment
from evac.server.auth import Guard, server_keys
from evac.server.config import ServerConfig
from evac.routing.hazards import HazardError, NoExitLeft
from evac.server.errors import (BadHazard, BadImage, InvalidInput, NoExitWouldRemain, NoMap, NotAligned, NotFound,
                                OutOfMap, Overloaded)
from evac.server.localization import FrameJob, LocalizationPool, Localized, check_image_bytes
from evac.server.messages import FrameUpload, PoseFrame, PoseReport
from evac.server.metrics import RATE_WINDOW_S, LiveValue, Metrics, probe_loop_lag, server_rss_bytes
from evac.server.navigator import Navigator
from evac.server.poses import Pose, alignment_to_api, heading_deg, pose_to_api
from evac.server.registry import Client, PoseSource, Registry
from evac.server.shedding import LoadShedder
from evac.server.state import DeviceStore

TICK_FRESH_PERIODS = 5
"""The tick counts as fresh while its field is younger than this many tick periods (at least 1 s)."""
SITE_MARGIN_M = 100.0
"""A pose up to this far (m) outside the floorplan's bounds is accepted (a device that has left the building:
no route); farther is no position on this site and is refused (422)."""
NEWCOMERS_EVERY_S = 1.0
"""Between re-plans, clients that arrived are placed by the policy this often (s); until then a client is
sent to its nearest exit. Their first route comes from a plan that saw them, as in the experiments, where
the plan at t = 0 places everyone."""
WORKER_ERRORS = {BadImage.status: BadImage, InvalidInput.status: InvalidInput}
"""The request errors a worker can report for a frame, by status."""


@dataclass
class EvacService:
    """Clients, navigator, localization workers and metrics of one running server.

    Arguments:
        config: the server's settings.
        pool: localization workers, None when the server has no map (poses only).
    """

    config: ServerConfig
    pool: LocalizationPool | None = None
    metrics: Metrics = field(default_factory=Metrics)
    started_at: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        self.plan = floorplan.load(self.config.floorplan)
        if not self.config.allow_leaks:
            refuse_leaks(self.plan)
        self.navigator = Navigator(self.plan, policy=self.config.policy, beta=self.config.beta,
                                   gamma=self.config.gamma, max_age_s=self.config.client_ttl_s)
        self.keys = server_keys(self.config.state_dir, self.config.keys_file)
        self.registry = Registry(workers=self.config.workers, store=DeviceStore(self.config.state_dir),
                                 token_ttl_s=self.config.token_ttl_s)
        self.guard = Guard(self.keys, self.registry)
        self.shedder = LoadShedder(config=self.config.shedding, retry_after_s=self.config.retry_after_s)
        self._tasks: list[asyncio.Task] = []
        self._replan_now = asyncio.Event()
        self.departures = np.zeros(len(self.plan.exits), dtype=int)
        self.metrics.live(self.live_values)

    async def start(self) -> None:
        """Start the workers (waiting for their maps to load), the tick loop and the loop-lag probe.

        The heap built so far (modules, floorplan tables, compiled kernels) is frozen out of the garbage
        collector: it lives as long as the server, and leaving it in would make every full collection
        walk it (pauses of 0.1 s and more, measured, while every reply waits).
        """
        if self.pool is not None:
            await self.pool.start()
        await self.navigator.tick()
        await self.navigator.replan(self.positions())
        gc.collect()
        gc.freeze()
        self._tasks = [asyncio.create_task(self._tick_forever()), asyncio.create_task(self._replan_forever()),
                       asyncio.create_task(probe_loop_lag(self._on_loop_lag, period_s=self.config.shedding.probe_s))]
        if self.pool is not None:
            self._tasks.append(asyncio.create_task(self.pool.watch()))

    def _on_loop_lag(self, lag_s: float) -> None:
        self.metrics.loop_lag.observe(lag_s)
        self.shedder.note_lag(lag_s)

    async def stop(self) -> None:
        """Stop the tick loop, the probe and the workers."""
        for task in self._tasks:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self.pool is not None:
            self.pool.stop()
        self.registry.store.close()

    async def _tick_forever(self) -> None:
        """Every 1/tick_hz: expire silent clients, recompute density and field."""
        period = 1.0 / self.config.tick_hz
        while True:
            started = time.monotonic()
            for client in self.registry.expire(ttl_s=self.config.client_ttl_s):
                self.navigator.remove(client.id)
                if self.pool is not None and client.worker >= 0:
                    with contextlib.suppress(Overloaded):  # a restarting worker has no state to drop
                        await self.pool.forget(client.id, worker=client.worker)
            await self.navigator.tick()
            await asyncio.sleep(max(0.0, period - (time.monotonic() - started)))

    def positions(self) -> dict:
        """The last floor position of every client still inside (id -> world xy)."""
        return {c.id: c.pose.xy for c in self.registry.clients.values() if c.pose is not None and c.left_by < 0}

    async def _replan_forever(self) -> None:
        """Every 1/replan_hz, or at once when the hazards change: re-plan every client's exit; in between,
        every :data:`NEWCOMERS_EVERY_S`, place the clients that arrived since (nobody else is moved)."""
        period = 1.0 / self.config.replan_hz
        while True:
            started = time.monotonic()
            self._replan_now.clear()  # a hazard changed during the re-plan wakes the next one at once
            await self.navigator.replan(self.positions())
            while not self._replan_now.is_set() and (left := period - (time.monotonic() - started)) > 0:
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._replan_now.wait(), min(left, NEWCOMERS_EVERY_S))
                if not self._replan_now.is_set() and period - (time.monotonic() - started) > NEWCOMERS_EVERY_S:
                    await self.navigator.place_newcomers(self.positions())

    def hazards_json(self) -> dict:
        """``GET /v1/hazards``: the hazards in force."""
        return {"hazards": [h.to_json() for h in self.navigator.hazards.in_force()],
                "version": self.navigator.hazards.version}

    def add_hazard(self, *, exit: str | None, polygon: list | None) -> dict:
        """``POST /v1/hazards``: close an exit or an area; the re-plan starts at once."""
        try:
            hazard = self.navigator.hazards.add(exit=exit, polygon=polygon)
        except NoExitLeft as err:
            raise NoExitWouldRemain(str(err)) from None
        except HazardError as err:
            raise BadHazard(str(err)) from None
        self._replan_now.set()
        return hazard.to_json()

    def remove_hazard(self, hazard_id: str) -> dict:
        """``DELETE /v1/hazards/{id}``: lift a hazard; the re-plan starts at once."""
        try:
            hazard = self.navigator.hazards.remove(hazard_id)
        except HazardError as err:
            raise NotFound(str(err)) from None
        self._replan_now.set()
        return hazard.to_json()

    def route_changes(self) -> dict:
        """Route changes (exit reassignments) per connected client: total, median, 95th percentile, max."""
        changes = np.array([c.route_changes for c in self.registry.clients.values()], dtype=float)
        if not len(changes):
            return {"total": 0, "median": 0.0, "p95": 0.0, "max": 0}
        return {"total": int(changes.sum()), "median": float(np.median(changes)),
                "p95": float(np.percentile(changes, 95)), "max": int(changes.max())}

    def reply(self, client: Client, *, success: bool, frame_ts: float, localized: Localized | None = None) -> dict:
        """The answer to a frame or pose: this result's pose and quality (``localized``: the frame's
        localization, None for a pose report), the client's route to its assigned exit, its alignment."""
        route = None
        if client.pose is not None:
            try:
                route, plan = self.navigator.route_json(client.pose.xy, heading_deg=heading_deg(client.pose),
                                                        client_id=client.id)
            except OutOfMap:
                client.route = None  # off the walkable floor: no route until it is back
            else:
                client.assign_route(plan)
        return {
            "success": success,
            "pose": pose_to_api(client.pose) if success else None,
            "confidence": None if localized is None else round(localized.confidence, 4),
            "position_std_m": None if localized is None or localized.position_std_m is None
            else round(localized.position_std_m, 4),
            "odometry": None if localized is None else localized.odometry,
            "frame_ts": frame_ts,
            "route": route,
            "alignment": self.alignment(client),
            "density_version": self.navigator.density_version,
        }

    @staticmethod
    def alignment(client: Client) -> dict | None:
        """The client's device-to-floorplan alignment for its reply (None before its first fit)."""
        fit = client.alignment.fit
        if fit is None or client.fitted_at is None:
            return None
        return alignment_to_api(fit.transform, convention=client.convention, residual_m=fit.rms_m,
                                pairs=int(fit.inliers.sum()), age_s=time.monotonic() - client.fitted_at)

    def accept_pose(self, client: Client, pose: Pose, *, frame_ts: float, source: PoseSource) -> None:
        """Record a client's floorplan pose and feed the density map; a pose in an open exit counts the client
        out (a departure by that exit) and takes it off the density map and the plan."""
        client.update_pose(pose, frame_ts=frame_ts, source=source)
        left_by = int(self.navigator.exits_reached(pose.xy)[0])
        if left_by >= 0 > client.left_by:
            self.departures[left_by] += 1
        client.left_by = left_by
        if left_by >= 0:
            self.navigator.remove(client.id)
        else:
            self.navigator.report(client.id, pose.xy)

    def handle_pose(self, client: Client, report: PoseReport) -> dict:
        """A pose tracked on the device; device-frame poses go through the client's alignment."""
        pose = report.pose
        if report.frame is PoseFrame.DEVICE:
            try:
                pose = Pose.from_matrix(client.alignment.to_floor(pose.matrix))
            except AlignmentError as err:
                raise NotAligned(str(err)) from None
        self.check_on_site(pose)
        self.accept_pose(client, pose, frame_ts=report.timestamp, source=PoseSource.POSE)
        return self.reply(client, success=True, frame_ts=report.timestamp)

    def check_on_site(self, pose: Pose) -> None:
        """OutOfMap for a pose more than :data:`SITE_MARGIN_M` outside the floorplan's bounds."""
        (x, y), (x0, y0), (width, height) = pose.xy, self.plan.origin, self.plan.size_m
        outside_m = max(x0 - x, x - x0 - width, y0 - y, y - y0 - height)
        if outside_m > SITE_MARGIN_M:
            raise OutOfMap(f"position ({x:.1f}, {y:.1f}) is {outside_m:.0f} m outside the floorplan (more than "
                           f"{SITE_MARGIN_M:g} m: not on this site)")

    def frame_start_deadline_s(self, client: Client) -> float:
        """How long after its arrival a client's frame may still start localizing and be answered within the frame
        budget (the budget less its worker's mean frame time)."""
        mean = self.pool.mean_frame_s(self.registry.worker_of(client)) if self.pool is not None else 0.0
        return max(0.0, self.config.frame_budget_s - mean)

    async def handle_frame(self, client: Client, upload: FrameUpload, *, waited_s: float = 0.0) -> dict:
        """A camera frame (that has already waited ``waited_s`` since it arrived): localize it on the client's
        worker, then answer with pose and route."""
        if self.pool is None:
            raise NoMap("this server was started without a map bundle (--map): it can only take poses")
        check_image_bytes(upload.image, max_bytes=self.config.max_image_bytes)
        job = FrameJob(client_id=client.id, image=upload.image, intrinsics=upload.intrinsics,
                       timestamp=upload.timestamp, device_pose=upload.device_pose, prior=upload.prior)
        started = time.perf_counter()
        outcome = await self.pool.localize(job, worker=self.registry.worker_of(client), waited_s=waited_s)
        if outcome.error is not None:
            raise WORKER_ERRORS[outcome.error_status](outcome.error)
        localized = outcome.localized
        self.metrics.observe_frame(localized=localized.success, worker_seconds=outcome.worker_seconds,
                                   wait_seconds=waited_s + time.perf_counter() - started - outcome.worker_seconds)
        if localized.success:
            self.accept_pose(client, Pose.from_matrix(localized.pose), frame_ts=upload.timestamp,
                             source=PoseSource.FRAME)
            if (upload.device_pose is not None and not localized.odometry
                    and client.alignment_due(self.config.alignment_interval_s)):
                await self.feed_alignment(client, upload, localized.pose)
        return self.reply(client, success=localized.success, frame_ts=upload.timestamp, localized=localized)

    async def feed_alignment(self, client: Client, upload: FrameUpload, floor_pose: np.ndarray) -> None:
        """Refit the client's alignment with a localized frame's device pose (a degenerate refit keeps the
        previous fit) and persist its pose pairs; a change of convention starts the alignment afresh."""
        if upload.convention is not client.convention:
            client.alignment, client.fitted_at, client.convention = DeviceFrameAlignment(), None, upload.convention
        with contextlib.suppress(AlignmentError):
            if await asyncio.to_thread(client.alignment.add, upload.device_pose, floor_pose) is not None:
                client.fitted_at = time.monotonic()
        await asyncio.to_thread(self.registry.save_alignment, client)

    def route_for(self, x: float, y: float) -> dict:
        """``GET /v1/route``: the route from any position, with no client attached."""
        route, _ = self.navigator.route_json(np.array([x, y]), heading_deg=None)
        return {"route": route, "density_version": self.navigator.density_version}

    def state(self) -> dict:
        """``GET /v1/state``: clients with pose, heading, route and freshness; exits with assigned counts."""
        now = time.monotonic()
        clients, assigned = [], np.zeros(len(self.plan.exits), dtype=int)
        for client in self.registry.clients.values():
            entry = {"id": client.id, "name": client.name, "source": client.source.value,
                     "last_seen_s": round(now - client.last_seen, 2),
                     "localized_s": None if client.localized_at is None else round(now - client.localized_at, 2),
                     "route_changes": client.route_changes, "frame_ts": client.frame_ts,
                     "out": client.left_by >= 0,
                     "position": None, "heading_deg": None,
                     "exit": None, "waypoints": None}
            if client.pose is not None:
                entry["position"] = [round(float(v), 3) for v in client.pose.xy]
                entry["heading_deg"] = round(heading_deg(client.pose), 1)
            if client.route is not None:
                entry["exit"] = client.route.exit_name
                entry["waypoints"] = client.route.waypoints
                assigned[client.route.exit_index] += int(client.left_by < 0)
            clients.append(entry)
        exits = [{"name": region.name, "centre": np.round(region.centre, 2).tolist(), "assigned": int(n),
                  "departures": int(out)} for region, n, out in zip(self.plan.exits, assigned, self.departures)]
        return {"clients": clients, "exits": exits, "policy": self.navigator.policy.name,
                "route_changes": self.route_changes(), "hazards": self.hazards_json()["hazards"],
                "replan_s": round(self.navigator.replan_seconds, 4), "replans": self.navigator.replans,
                "newcomer_plans": self.navigator.newcomer_plans,
                "density_version": self.navigator.density_version,
                "field_age_s": round(now - self.navigator.computed_at, 3),
                "frames_per_s": self.metrics.frames_per_second(),
                "localized_fraction": self.metrics.localized_fraction(),
                "uptime_s": round(now - self.started_at, 1)}

    def live_values(self) -> list[LiveValue]:
        """The service's state as metrics, read at every scrape."""
        depths = self.pool.queue_depths() if self.pool is not None else []
        changes = self.route_changes()
        return [
            LiveValue(name="clients", help="Devices live (reported within the client TTL)", value=len(self.registry.clients)),
            LiveValue(name="density_version", help="Version of the density map the routes use",
                      value=self.navigator.density_version),
            LiveValue(name="field_compute_seconds", help="Time the last density + cost-to-go recomputation took",
                      value=self.navigator.field_seconds),
            LiveValue(name="field_age_seconds", help="Age of the cost-to-go field the routes come from",
                      value=time.monotonic() - self.navigator.computed_at),
            LiveValue(name="ticks", help="Density and field recomputations", value=self.navigator.ticks, counter=True),
            LiveValue(name="replans", help="Re-plans of every client's exit by the advice policy",
                      value=self.navigator.replans, counter=True),
            LiveValue(name="newcomer_plans", help="Plans between re-plans that placed clients who had arrived",
                      value=self.navigator.newcomer_plans, counter=True),
            LiveValue(name="replan_seconds", help="Time the last re-plan took", value=self.navigator.replan_seconds),
            LiveValue(name="departures", help="Clients counted out of the building (a pose in an open exit); "
                      "per exit in /v1/state", value=int(self.departures.sum()), counter=True),
            LiveValue(name="hazards", help="Hazards in force", value=len(self.navigator.hazards.hazards)),
            LiveValue(name="route_changes_total", help="Route changes (exit reassignments) of the connected clients",
                      value=changes["total"]),
            LiveValue(name="route_changes_per_client", help="Route changes per connected client", label="statistic",
                      value={k: changes[k] for k in ("median", "p95", "max")}),
            LiveValue(name="queue_depth", help="Frames waiting or running per localization worker",
                      value={str(i): d for i, d in enumerate(depths)}, label="worker"),
            LiveValue(name="frames_per_second", help=f"Frames processed per second over the last {RATE_WINDOW_S:g} s",
                      value=self.metrics.frames_per_second()),
            LiveValue(name="localized_fraction", help="Fraction of processed frames that were localized",
                      value=self.metrics.localized_fraction()),
            LiveValue(name="refused", help="Requests the load shedder refused, by status", label="status",
                      value={str(k): v for k, v in self.shedder.refused.items()}),
            LiveValue(name="rss_bytes", help="Resident memory of the master and its worker processes",
                      value=server_rss_bytes()),
            LiveValue(name="master_cpu_seconds", help="CPU time of the master process", value=time.process_time()),
        ]

    def readiness(self) -> dict:
        """``GET /readyz``: whether the map is loaded, the workers are alive and the tick is fresh; why not."""
        tick_age = time.monotonic() - self.navigator.computed_at
        fresh_s = max(TICK_FRESH_PERIODS / self.config.tick_hz, 1.0)
        tick_fresh = self.navigator.ticks > 0 and tick_age <= fresh_s
        workers = self.pool.worker_states() if self.pool is not None else []
        dead = [f"localization worker {i} (pid {w['pid']}) is not alive" for i, w in enumerate(workers) if not w["alive"]]
        reasons = dead + ([] if tick_fresh else [f"the routes' field is {tick_age:.1f} s old (fresh within {fresh_s:g} s)"])
        return {"ready": not reasons, "reasons": reasons, "map_loaded": bool(workers) and not dead,
                "map": None if self.config.map_dir is None else str(self.config.map_dir), "workers": workers,
                "tick_age_s": round(tick_age, 3), "tick_fresh": tick_fresh}
