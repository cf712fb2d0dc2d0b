"""Running the server: blocking for ``evac serve``, or in a background thread for tests and the demo."""

from __future__ import annotations

import asyncio
import signal
import socket
import ssl
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

import uvicorn

from evac.server.app import create_app
from evac.core.keys import KEYS_FILE, Keys, read_keys
from evac.core.errors import EvacError
from evac.server.config import ServerConfig
from evac.server.localization import BackendFactory, Launcher, LocalizationPool, ProcessLauncher
from evac.server.service import EvacService

STARTUP_TIMEOUT_S = 120.0


class TlsError(EvacError):
    """A certificate or key that cannot serve HTTPS."""


def build_service(config: ServerConfig, *, backend: BackendFactory | None = None, backend_args: tuple = ()) -> EvacService:
    """The service of a config: with localization workers when there is a map (or an explicit backend).

    Arguments:
        config: server settings.
        backend: picklable factory of the workers' frame backend; default: the map bundle's localizer.
        backend_args: its arguments; default ``(config.map_dir, config.localizer)``.
    """
    check_tls(config)
    pool = None
    if backend is None and config.map_dir is not None:
        check_map(config)
    if backend is not None or config.map_dir is not None:
        from evac.server.backends import map_localizer

        pool = LocalizationPool(factory=backend or map_localizer,
                                args=backend_args or (str(config.map_dir), config.localizer), workers=config.workers,
                                queue_per_worker=config.queue_per_worker, budget_s=config.frame_budget_s,
                                retry_after_s=config.retry_after_s,
                                pinned=config.pin_clients, launcher=launcher(config))
    return EvacService(config=config, pool=pool)


def launcher(config: ServerConfig) -> Launcher:
    """Where the config's localization workers run."""
    if config.backend == "ray":
        from evac.server.ray_backend import RayLauncher

        ray_launcher = RayLauncher(address=config.ray_address, retry_after_s=config.retry_after_s)
        ray_launcher.join(config.workers)
        return ray_launcher
    return ProcessLauncher(retry_after_s=config.retry_after_s)


def check_tls(config: ServerConfig) -> None:
    """Refuse a certificate without its key (or the reverse), or a pair that does not load, with one clear line."""
    if (config.certfile is None) != (config.keyfile is None):
        raise TlsError("--certfile and --keyfile go together (the certificate and its private key, PEM)")
    if config.certfile is not None:
        try:
            ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(config.certfile, config.keyfile)
        except (OSError, ssl.SSLError) as err:
            raise TlsError(f"cannot load the certificate {config.certfile} with the key {config.keyfile}: "
                           f"{getattr(err, 'strerror', None) or err}") from None


def check_map(config: ServerConfig) -> None:
    """Refuse, with the bundle's own message, a map that is missing, corrupt, built for another floor or did
    not pass its self-check."""
    from evac import floorplan
    from evac.mapping.bundle import load_bundle
    from evac.mapping.selfcheck import require_passed

    bundle = load_bundle(config.map_dir, floorplan=floorplan.load(config.floorplan))
    require_passed(bundle.stats, config.map_dir)


def uvicorn_config(service: EvacService, *, host: str, port: int) -> uvicorn.Config:
    """uvicorn settings: one process, uvloop + httptools when installed, no access log, the load shedder in front,
    TLS when the config has a certificate."""
    config = service.config
    return uvicorn.Config(service.shedder.middleware(create_app(service)), host=host, port=port, log_level="warning",
                          access_log=False, loop="auto", http="auto", ws="websockets-sansio", lifespan="on",
                          ws_max_size=8 * 1024 * 1024, ssl_certfile=config.certfile, ssl_keyfile=config.keyfile)


def base_url(config: ServerConfig, host: str, port: int) -> str:
    """``http(s)://host:port`` of a server with this config."""
    return f"{'https' if config.certfile is not None else 'http'}://{host}:{port}"


GIL_SWITCH_INTERVAL_S = 0.0005
"""How often the interpreter hands the GIL between threads (Python's default is 5 ms): the tick's and the
re-plan's threads then hold up the event loop's replies for at most this long at a time."""


def serve(service: EvacService, *, host: str = "127.0.0.1", port: int = 8000) -> None:
    """Serve until interrupted."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    uvicorn.Server(uvicorn_config(service, host=host, port=port)).run()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


@dataclass
class BackgroundServer:
    """A server on a loopback port in a thread: ``with BackgroundServer(service) as url: ...``."""

    service: EvacService
    host: str = "127.0.0.1"
    port: int = field(default_factory=free_port)
    _server: uvicorn.Server | None = None
    _thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """Base URL, e.g. ``http://127.0.0.1:8123``."""
        return base_url(self.service.config, self.host, self.port)

    @property
    def keys(self) -> Keys:
        """The server's enrolment and operator keys."""
        return self.service.keys

    def __enter__(self) -> str:
        self._server = uvicorn.Server(uvicorn_config(self.service, host=self.host, port=self.port))
        self._thread = threading.Thread(target=lambda: asyncio.run(self._server.serve()), daemon=True)
        self._thread.start()
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not start (see the log above)")
            time.sleep(0.05)
        return self.url

    def __exit__(self, *exc) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=30)


@dataclass
class ServerProcess:
    """``evac serve`` in a child process (its own interpreter, so clients in this process do not share
    its GIL): ``with ServerProcess(config) as url: ...``; stopped with SIGINT (uvicorn's graceful stop).
    Without ``config.state_dir`` the server keeps its state in a temporary folder removed at the end."""

    config: ServerConfig
    host: str = "127.0.0.1"
    port: int = field(default_factory=free_port)
    log: Path | None = None
    _process: subprocess.Popen | None = None
    _output: object = None
    _scratch: tempfile.TemporaryDirectory | None = None

    @property
    def url(self) -> str:
        """Base URL, e.g. ``http://127.0.0.1:8123``."""
        return base_url(self.config, self.host, self.port)

    @property
    def state_dir(self) -> Path:
        """The server's state folder (a temporary one unless the config names one)."""
        if self.config.state_dir is not None:
            return Path(self.config.state_dir)
        if self._scratch is None:
            self._scratch = tempfile.TemporaryDirectory(prefix="evac-state-")
        return Path(self._scratch.name)

    @property
    def keys(self) -> Keys:
        """The server's enrolment and operator keys (readable once it has started)."""
        return read_keys(self.config.keys_file or self.state_dir / KEYS_FILE)

    def command(self) -> list[str]:
        """The ``evac serve`` command line of the config (a localizer config travels as a JSON file
        next to the log, or in the temporary folder)."""
        config = self.config
        command = [sys.executable, "-m", "evac.cli", "serve", "--floorplan", str(config.floorplan),
                   "--workers", str(config.workers), "--host", self.host, "--port", str(self.port),
                   "--policy", config.policy, "--tick-hz", str(config.tick_hz),
                   "--replan-hz", str(config.replan_hz), "--client-ttl", str(config.client_ttl_s),
                   "--beta", repr(config.beta), "--gamma", repr(config.gamma), "--state", str(self.state_dir),
                   "--token-ttl", repr(config.token_ttl_s), "--frame-budget", repr(config.frame_budget_s)]
        if config.keys_file is not None:
            command += ["--keys", str(config.keys_file)]
        if config.certfile is not None:
            command += ["--certfile", str(config.certfile), "--keyfile", str(config.keyfile)]
        for origin in config.cors_origins:
            command += ["--cors-origin", origin]
        if config.map_dir is not None:
            command += ["--map", str(config.map_dir)]
        if config.backend != "process":
            command += ["--backend", config.backend] + (["--ray-address", config.ray_address] if config.ray_address else [])
        if not config.pin_clients:
            command += ["--no-pinning"]
        if config.localizer is not None:
            from evac.core.arguments import write_json
            from evac.core.confs import to_dict

            folder = self.log.parent if self.log is not None else Path(tempfile.gettempdir())
            command += ["--config", str(write_json(folder / f"localizer-{self.port}.json", to_dict(config.localizer)))]
        return command

    def __enter__(self) -> str:
        self._output = open(self.log, "w") if self.log is not None else subprocess.DEVNULL
        self._process = subprocess.Popen(self.command(), stdout=self._output, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline and self._process.poll() is None:
            try:
                # our own child on loopback: its (maybe self-signed) certificate is not what this probe checks
                if httpx.get(self.url + "/healthz", timeout=2, verify=False).status_code == 200:
                    return self.url
            except httpx.HTTPError:
                time.sleep(0.3)
        self.__exit__()
        raise RuntimeError(f"the server did not start (exit code {self._process.returncode}; log: {self.log})")

    def __exit__(self, *exc) -> None:
        if self._process.poll() is None:
            self._process.send_signal(signal.SIGINT)
            try:
                self._process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        if self._output is not subprocess.DEVNULL:
            self._output.close()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None
