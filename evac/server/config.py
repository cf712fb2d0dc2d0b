"""Settings of one server instance."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from evac.density.kernel import GAMMA
from evac.routing.grid import BETA
from evac.routing.policy import REPLAN_EVERY_S
from evac.server.registry import TOKEN_TTL_S
from evac.server.shedding import SheddingConfig

if TYPE_CHECKING:
    from evac.localize.localizer import LocalizerConfig

BACKENDS = ("process", "ray")
"""Where localization workers can run (:attr:`ServerConfig.backend`)."""
FRAME_BUDGET_S = 0.4
"""Default frame budget (s): the frame target's p99 latency. With 2 workers, 6 headsets x 4 Hz on the whole-school
map, a 1 s budget answered 22.7-23.8 frames/s at p99 426-735 ms; 0.4 s answered 23.5-23.6 at p99 308-331 ms (walks
101-104, where it was chosen), and 23.0-23.1 at p99 381-393 ms on walks 103-106 (1 s there: 21.5-23.9 at 381-771 ms),
refusing 0.4-0.9 % of the frames with 503 + Retry-After."""


@dataclass(frozen=True, kw_only=True)
class ServerConfig:
    """Everything a server instance is built from (``evac serve`` fills it from its options).

    Attributes:
        floorplan: floorplan YAML the routes are planned on.
        map_dir: map bundle for frame localization; None serves poses only.
        allow_leaks: serve a floorplan whose walkable space leaks to the outside
            (:func:`evac.floorplan.check.refuse_leaks`; ``evac serve --allow-leaks``).
        workers: localization workers (processes, or Ray replicas).
        queue_per_worker: frames waiting or running per worker before the server answers 503.
        policy: the advice policy (:class:`evac.routing.policy.PolicyName`; ``best`` is the recommended one).
        frame_budget_s: a frame that would wait for a busy worker and be answered later than this (s; the frames
            queued ahead of it at the worker's mean frame time) is refused with 503 instead of waiting
            (``evac serve --frame-budget``).
        tick_hz: rate (Hz) at which the density map and the routes' ETAs are recomputed.
        replan_hz: rate (Hz) at which the policy re-plans every client's exit (and at once on a hazard change);
            by default the simulations' cadence (:data:`evac.routing.policy.REPLAN_EVERY_S`), so the server serves
            exactly what the experiments measured;
            a re-plan of 2,000 people on the bundled school takes tens of milliseconds (``evac bench advice``).
        client_ttl_s: a client that has not reported for this long (s) expires.
        max_image_bytes: larger uploads (bytes) are refused with 413.
        beta: distance-versus-density weight of the step cost, in [0, 1] (the paper's value,
            :data:`evac.routing.grid.BETA`; ``evac serve --beta``).
        gamma: density kernel gain (the paper's value, :data:`evac.density.kernel.GAMMA`; ``evac serve --gamma``).
        localizer: the workers' localizer settings (``evac serve --conf/--config``, a preset of
            :data:`evac.localize.localizer.LOCALIZER_CONFS` with overrides); None: the ``default`` preset.
        retry_after_s: the Retry-After (s) a client is told when the server is overloaded or it sends too fast.
        shedding: limits of the overload shedder (:class:`evac.server.shedding.SheddingConfig`).
        alignment_interval_s: a device's frame alignment is refitted at most this often (s; a robust refit
            costs tens of milliseconds of the master's time; device drift is slow).
        state_dir: folder of the persistent state (``keys.json``, the device database); None keeps
            everything in memory with fresh keys (a server in a test). ``evac serve --state``.
        keys_file: ``keys.json`` to use instead of the state folder's (``evac serve --keys``).
        token_ttl_s: lifetime (s) of a device token from enrolment (:data:`evac.server.registry.TOKEN_TTL_S`).
        certfile: PEM certificate (chain): serve HTTPS and WSS (phones' browsers give the camera to HTTPS pages
            only); None serves plain HTTP. ``evac serve --certfile``.
        keyfile: PEM private key of ``certfile`` (``evac serve --keyfile``).
        cors_origins: browser origins allowed to call the API from their pages (``evac serve --cors-origin``,
            repeatable); empty: same origin only.
        backend: where the localization workers run: ``process`` (local processes) or ``ray`` (Ray actors,
            :mod:`evac.server.ray_backend`).
        ray_address: the Ray cluster to join (``ray start``'s address, or ``auto``); None starts a local
            one inside the server with ``workers`` CPUs.
        pin_clients: a client's frames always go to the same worker (its tracker keeps the last frame's
            matches); False: to the least busy worker, which tracks from the prior the frame carries.
    """

    floorplan: Path
    map_dir: Path | None = None
    allow_leaks: bool = False
    workers: int = 2
    queue_per_worker: int = 4
    policy: str = "best"
    frame_budget_s: float = FRAME_BUDGET_S
    tick_hz: float = 5.0
    replan_hz: float = 1.0 / REPLAN_EVERY_S
    client_ttl_s: float = 10.0
    max_image_bytes: int = 4 * 1024 * 1024
    beta: float = BETA
    gamma: float = GAMMA
    localizer: LocalizerConfig | None = None
    retry_after_s: int = 1
    shedding: SheddingConfig = SheddingConfig()
    alignment_interval_s: float = 1.0
    state_dir: Path | None = None
    keys_file: Path | None = None
    token_ttl_s: float = TOKEN_TTL_S
    certfile: Path | None = None
    keyfile: Path | None = None
    cors_origins: tuple[str, ...] = ()
    backend: str = "process"
    ray_address: str | None = None
    pin_clients: bool = True
