"""Served advice in the loop: a simulated crowd whose every person is a pose client of a server.

The crowd walks in our simulator in real time (one tick of simulated time per tick of wall time, or
as fast as the machine allows); every person is an :class:`evac.client.AsyncClient` that reports their
position on its ``/v1/stream`` every :data:`REPORT_EVERY_S` and walks the route the server last sent them:
through its gates, if any (route-level advice), then along the walking-distance field of its exit (the field
the server's ``nearest`` and ``best`` routes are read from).
"""

from __future__ import annotations

import asyncio
import threading
import time

import httpx
import numpy as np

from evac.client import AsyncClient, ClientConfig, ClientError, Refused, Reply, Stream
from evac.core.errors import EvacError
from evac.core.keys import Keys, bearer_headers
from evac.core.trajectory import pose_matrix
from evac.routing.grid import GridGraph
from evac.routing.paths import GateFields, Path
from evac.routing.policy import Policy
from evac.sim.advising import GateFollower
from evac.sim.crowd import CrowdSim, EgressRecord

REPORT_EVERY_S = 0.5
"""How often each simulated person reports their position, seconds of wall time."""
ORIENTATION = np.array([0.5, -0.5, 0.5, -0.5])
"""The camera orientation sent with every pose, [qx, qy, qz, qw] (looking along +x; only the position matters)."""
CAMERA_HEIGHT_M = 1.6
"""Height of the reported camera above the floor."""
REGISTRATION_CONNECTIONS = 8
"""HTTP connections the crowd registers over."""
ANSWER_TIMEOUT_S = 30.0
"""Longest wait for the answer to one pose before the person's client counts as failed."""


class ServedError(EvacError):
    """The server cannot be reached or refuses the simulated clients."""


class ServedAdviser(GateFollower):
    """Routes as a server sends them to the crowd's pose clients (the interface of :class:`sim.advising.Adviser`).

    Arguments:
        policy: the server's policy on the floor's graph; only its walking-distance fields and network are used.
        people: crowd size.
    """

    def __init__(self, policy: Policy, people: int) -> None:
        super().__init__(policy, people)
        self.changes = np.zeros(people, dtype=int)
        self.names = policy.graph.plan.exit_names()
        self.graph: GridGraph = policy.graph
        self.xy = np.zeros((people, 2))
        self.active = np.ones(people, dtype=bool)
        self.served_once = np.zeros(people, dtype=bool)

    @property
    def switches(self) -> int:
        """Exit changes the server made after each person's first route."""
        return int(self.changes.sum())

    def start(self, xy: np.ndarray) -> np.ndarray:
        """Everyone's exit at the start: the served one, the nearest for whoever has no reply yet."""
        self.xy[:] = xy
        unserved = ~self.served_once
        self.exits[unserved] = self.fields.best_exit(self.graph.node_at(xy))[unserved]
        return self.exits

    def update(self, time_s: float, people: np.ndarray, xy: np.ndarray) -> None:
        """Record where the people still inside are (the clients report it) and drop the gates they came through."""
        self.xy[people] = xy
        self._pass_gates(people, xy)

    def observe(self, time_s: float, xy: np.ndarray, active: np.ndarray) -> None:
        """After every tick: where the people who just left stand (in their exit; their clients report it once more,
        so the server counts them out then)."""
        out = self.active & ~active
        self.xy[out] = xy[out]
        self.active[out] = False

    def closed_exits(self, time_s: float) -> np.ndarray:
        """No exit is physically closed in the closed loop (hazards are the server's)."""
        return np.zeros(len(self.names), dtype=bool)

    def served(self, person: int, exit_name: str, gates: Path = ()) -> None:
        """A reply's route for ``person``: its exit and the gates still ahead (none once they are out)."""
        if not self.active[person]:
            return
        exit_index = self.names.index(exit_name)
        if self.exits[person] != exit_index:
            self.changes[person] += int(self.served_once[person])
            self.exits[person] = exit_index
        if gates and self.gate_fields is None:
            self.gate_fields = GateFields(self.graph, self.policy.network)
        self._give_gates(person, gates)
        self.served_once[person] = True


async def _client(url: str, http: httpx.AsyncClient, person: int, adviser: ServedAdviser, done: threading.Event,
                  errors: list[str], keys: Keys | None) -> None:
    """One person's client: register and open the stream (just before streaming, so nobody expires while the
    others register), report the position every REPORT_EVERY_S and once more when out, apply each reply's route."""
    config = ClientConfig(server=url, name=f"sim {person}", enrolment_key=None if keys is None else keys.enrolment)
    client = AsyncClient(config, http=http)
    try:
        async with client.stream() as stream:
            while not done.is_set() and adviser.active[person]:
                await _report(stream, person, adviser, errors)
                await asyncio.sleep(REPORT_EVERY_S)
            if not done.is_set():
                await _report(stream, person, adviser, errors)  # standing in the exit: the server counts them out
    except ClientError as err:
        errors.append(str(err))


async def _report(stream: Stream, person: int, adviser: ServedAdviser, errors: list[str]) -> None:
    """Send the person's position and apply the answer's route (a refusal is an error; a pose not sent while
    the stream reconnects is sent again at the next report)."""
    x, y = adviser.xy[person]
    pose = pose_matrix(np.array([x, y, CAMERA_HEIGHT_M]), ORIENTATION)
    if await stream.send_pose(pose, timestamp=time.monotonic()) is None:
        return
    answer = await stream.next_answer(ANSWER_TIMEOUT_S)
    if isinstance(answer, Reply) and answer.route is not None:
        adviser.served(person, answer.route.exit, answer.route.gates)
    elif isinstance(answer, Refused):
        errors.append(f"{answer.status}: {answer.detail}")
    elif answer is None:
        errors.append(f"no answer to a pose within {ANSWER_TIMEOUT_S:.0f} s")


def server_replans(url: str, keys: Keys | None = None) -> int:
    """How many re-plans the server at ``url`` has made (``evac_replans_total`` of ``GET /metrics``)."""
    try:
        text = httpx.get(f"{url}/metrics", timeout=10.0, headers=_operator(keys)).text
    except httpx.HTTPError as err:
        raise ServedError(f"cannot read the metrics of the server at {url}: {err}") from None
    for line in text.splitlines():
        if line.startswith("evac_replans_total "):
            return int(float(line.split()[1]))
    raise ServedError(f"the server at {url} reports no evac_replans_total")


def _operator(keys: Keys | None) -> dict[str, str]:
    """Headers with the operator key, when known."""
    return bearer_headers(keys.operator) if keys is not None else {}


def server_policy(url: str, keys: Keys | None = None) -> str:
    """The policy the server at ``url`` serves (``GET /v1/state``, an operator endpoint)."""
    try:
        return httpx.get(f"{url}/v1/state", timeout=10.0, headers=_operator(keys)).json()["policy"]
    except (httpx.HTTPError, ValueError, KeyError) as err:
        raise ServedError(f"cannot read the policy of the server at {url}: {err}") from None


def run_served(sim: CrowdSim, starts: np.ndarray, policy: Policy, *, url: str,
               keys: Keys | None = None) -> tuple[EgressRecord, np.ndarray, float]:
    """Evacuate the crowd at ``starts`` in real time, every person routed by the server at ``url``
    (``keys``: the server's ``keys.json``, to enrol the people and read its state).

    Returns:
        The evacuation record, each person's route changes, and the most the simulation fell behind
        real time (s; the clients report positions that much late).
    Raises:
        ServedError: the server cannot be reached, refuses the clients, or a client's stream fails.
    """
    url = url.rstrip("/")
    adviser = ServedAdviser(policy, len(starts))
    adviser.start(np.asarray(starts, dtype=float))
    done, errors = threading.Event(), []
    clients = threading.Thread(target=lambda: asyncio.run(_all_clients(url, len(starts), adviser, done, errors, keys)),
                               daemon=True)
    clients.start()
    deadline = time.monotonic() + 120.0
    while not adviser.served_once.all() and time.monotonic() < deadline and not errors:
        time.sleep(0.05)  # everyone has a first route before anyone walks
    if errors or not adviser.served_once.all():
        done.set()
        raise ServedError(f"the server did not route every simulated person: {(errors or ['timeout'])[0]}")
    seen = server_replans(url, keys)
    while server_replans(url, keys) < seen + 2 and time.monotonic() < deadline + 60.0:
        time.sleep(0.1)  # a re-plan that saw the whole crowd, as the in-process run plans at t = 0
    time.sleep(2 * REPORT_EVERY_S)  # and a reply carrying it to everyone
    adviser.changes[:] = 0  # the evacuation starts now: changes count from here
    began = time.monotonic()

    behind = [0.0]

    def pace(t: float) -> None:
        ahead = began + t - time.monotonic()
        behind[0] = max(behind[0], -ahead)
        time.sleep(max(0.0, ahead))

    try:
        record = sim.evacuate(starts, adviser, observer=adviser.observe, pace=pace)
    finally:
        done.set()
        clients.join(timeout=10.0)
    if errors:
        raise ServedError(f"a simulated client failed: {errors[0]}")
    return record, adviser.changes.copy(), behind[0]


async def _all_clients(url: str, people: int, adviser: ServedAdviser, done: threading.Event,
                       errors: list[str], keys: Keys | None) -> None:
    """Every person's client, concurrently (registrations over a few shared HTTP connections)."""
    limits = httpx.Limits(max_connections=REGISTRATION_CONNECTIONS)
    async with httpx.AsyncClient(base_url=url, timeout=30.0, limits=limits) as http:
        await asyncio.gather(*(_client(url, http, person, adviser, done, errors, keys) for person in range(people)))
