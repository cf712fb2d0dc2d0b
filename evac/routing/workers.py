"""The paper's master/worker scheme (its Fig. 8) with worker processes, in two modes.

- ``Mode.PER_USER`` (the paper's): the master owns the density map and pushes each
  update to the workers; every worker runs a per-user planner (e.g. multi-destination
  A*) for its share of the users.
- ``Mode.FIELD`` (ours): the master computes the cost-to-go field once per update and
  pushes it; workers only read their users' paths off it.

Workers are separate processes (``spawn``), each with its own grid graph (the floorplan's people-sized
grid, :mod:`routing.resolution`); messages go
over pipes. With one worker nothing is spawned and everything runs in-process.
"""

from __future__ import annotations

import multiprocessing as mp
from enum import Enum
from multiprocessing.connection import Connection

import numpy as np

from evac.floorplan.model import Floorplan
from evac.routing.field import CostField, compute_field
from evac.routing.grid import BETA
from evac.routing.planners import Algorithm, Planner
from evac.routing.plans import Plans, concat_plans, plans_from_field
from evac.routing.resolution import people_grid


class Mode(str, Enum):
    """How the work of one density update is split."""

    PER_USER = "per-user"
    FIELD = "field"


def _worker_loop(plan: Floorplan, conn: Connection) -> None:
    """A worker: keeps the latest density pushed by the master and answers plan/follow requests."""
    planner = Planner(people_grid(plan).graph)
    planner.plan(np.zeros(1, dtype=np.int64), None, algorithm=Algorithm.MDASTAR)  # load compiled code
    density = None
    while True:
        message = conn.recv()
        kind = message[0]
        if kind == "stop":
            break
        if kind == "density":
            density = message[1]
        elif kind == "plan":
            _, starts, algorithm, beta = message
            conn.send(planner.plan(starts, density, algorithm=algorithm, beta=beta))
        elif kind == "follow":
            _, cost, next_node, exit_index, starts = message
            field = CostField(graph=planner.graph, cost=cost, next_node=next_node, exit_index=exit_index)
            conn.send(plans_from_field(field, starts))


class WorkerPool:
    """A master with ``workers`` worker processes (or none for ``workers=1``).

    Arguments:
        plan: the floorplan every worker routes on.
        workers: number of workers; 1 runs in-process.

    Use as a context manager so the processes are stopped.
    """

    def __init__(self, plan: Floorplan, *, workers: int = 1):
        if workers < 1:
            raise ValueError("workers must be >= 1")
        self.planner = Planner(people_grid(plan).graph)
        self.workers = workers
        self._density: np.ndarray | None = None
        self._pipes: list[Connection] = []
        self._processes: list[mp.Process] = []
        if workers > 1:
            context = mp.get_context("spawn")
            for _ in range(workers):
                here, there = context.Pipe()
                process = context.Process(target=_worker_loop, args=(plan, there), daemon=True)
                process.start()
                self._pipes.append(here)
                self._processes.append(process)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the worker processes."""
        for pipe in self._pipes:
            pipe.send(("stop",))
        for process in self._processes:
            process.join(timeout=5)
        self._pipes, self._processes = [], []

    def push_density(self, node_density: np.ndarray | None) -> None:
        """Make ``node_density`` (n,) per node, or None, the density of the next requests."""
        self._density = node_density
        for pipe in self._pipes:
            pipe.send(("density", node_density))

    def plan(self, starts: np.ndarray, *, mode: Mode | str = Mode.FIELD,
             algorithm: Algorithm | str = Algorithm.MDASTAR, beta: float = BETA) -> Plans:
        """Routes of ``starts`` for the pushed density.

        Arguments:
            starts: (N,) start nodes.
            mode: per-user planners on the workers, or one field on the master.
            algorithm: the per-user planner (``Mode.PER_USER`` only).
            beta: distance weight.
        """
        starts = np.ascontiguousarray(starts, dtype=np.int64)
        if Mode(mode) is Mode.FIELD:
            field = compute_field(self.planner.graph, self._density, beta=beta)
            if not self._pipes:
                return plans_from_field(field, starts)
            shares = np.array_split(starts, len(self._pipes))
            for pipe, share in zip(self._pipes, shares):
                pipe.send(("follow", field.cost, field.next_node, field.exit_index, share))
        else:
            if not self._pipes:
                return self.planner.plan(starts, self._density, algorithm=algorithm, beta=beta)
            shares = np.array_split(starts, len(self._pipes))
            for pipe, share in zip(self._pipes, shares):
                pipe.send(("plan", share, Algorithm(algorithm), beta))
        return concat_plans([pipe.recv() for pipe in self._pipes])
