"""Scenarios of ``evac simulate --scenario``: where the crowd starts and which hazards start when.

- ``uniform``: everyone uniformly over the free floor.
- ``assembly``: :data:`ASSEMBLY_SHARE` of the people in the floor's :data:`ASSEMBLY_ROOMS` largest rooms
  (door-bounded rooms; on a floor without doors, the largest regions of its flow network), the rest uniform.
- ``blocked-exit``: the exit that ``nearest`` would load most with the trial's crowd closes at t = 0;
  ``blocked-exit-20``: the same exit closes at t = :data:`LATE_FIRE_S` (a fire breaks out).
- a YAML file: ``crowd`` (a list of ``{rect: [x0, y0, x1, y1], share: S}``, the rest uniform) and
  ``hazards`` (a list of ``{exit: NAME}`` or ``{polygon: [[x, y], ...]}``, each with an optional ``start_s``).

Hazards are :class:`evac.routing.hazards.Hazard` objects in a :class:`~evac.routing.hazards.HazardBook`,
as in the server.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from evac.core.errors import EvacError
from evac.floorplan.model import Floorplan, room_areas
from evac.routing.grid import GridGraph
from evac.routing.hazards import HazardBook, HazardError
from evac.routing.network import build_network
from evac.routing.policy import LiveState, make_policy
from evac.sim.spawn import sample_starts, sample_weighted

ASSEMBLY_SHARE = 0.7
"""Share of the people in the largest rooms in ``assembly``."""
ASSEMBLY_ROOMS = 3
"""How many of the largest rooms hold them."""
LATE_FIRE_S = 20.0
"""When the exit closes in ``blocked-exit-20``, seconds."""


class ScenarioError(EvacError):
    """An unknown scenario name or a scenario file that cannot be used."""


class ScenarioName(str, enum.Enum):
    """The built-in scenarios."""

    UNIFORM = "uniform"
    ASSEMBLY = "assembly"
    BLOCKED_EXIT = "blocked-exit"
    BLOCKED_EXIT_LATE = "blocked-exit-20"


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A crowd and its hazards.

    Attributes:
        name: the scenario's name (a built-in name or the file's stem).
        rects: ((x0, y0, x1, y1), share) crowd shares per world rectangle; the rest start uniformly.
        assembly: put :data:`ASSEMBLY_SHARE` of the crowd in the :data:`ASSEMBLY_ROOMS` largest rooms.
        hazards: dicts ``exit``/``polygon``/``start_s`` as :meth:`HazardBook.add` takes them.
        block_busiest_at_s: close the exit ``nearest`` loads most at this time (None: no such hazard).
    """

    name: str
    rects: tuple[tuple[tuple[float, float, float, float], float], ...] = ()
    assembly: bool = False
    hazards: tuple[dict, ...] = ()
    block_busiest_at_s: float | None = None

    def starts(self, plan: Floorplan, agents: int, rng: np.random.Generator) -> np.ndarray:
        """Start positions of one trial."""
        if self.assembly:
            return sample_weighted(plan, agents, rng, parts=[(largest_rooms(plan), ASSEMBLY_SHARE)])
        if self.rects:
            return sample_weighted(plan, agents, rng, parts=[(_rect_mask(plan, r), s) for r, s in self.rects])
        return sample_starts(plan, agents, rng)

    def hazard_book(self, graph: GridGraph, starts: np.ndarray) -> HazardBook | None:
        """The trial's hazards (None when there are none).

        Raises:
            ScenarioError: a hazard the floor cannot take (unknown exit, bad polygon, every exit closed).
        """
        if not self.hazards and self.block_busiest_at_s is None:
            return None
        book = HazardBook(graph)
        specs = list(self.hazards)
        if self.block_busiest_at_s is not None:
            specs.append({"exit": busiest_exit(graph, starts), "start_s": self.block_busiest_at_s})
        for spec in specs:
            try:
                book.add(**spec)
            except (HazardError, TypeError) as err:
                raise ScenarioError(f"scenario {self.name}: hazard {spec}: {err}") from None
        return book


def busiest_exit(graph: GridGraph, starts: np.ndarray) -> str:
    """Name of the exit that ``nearest`` sends most of the crowd at ``starts`` to."""
    exits = make_policy("nearest", graph).plan(LiveState(xy=starts)).exits
    return graph.plan.exit_names()[int(np.bincount(exits, minlength=len(graph.plan.exits)).argmax())]


def largest_rooms(plan: Floorplan, count: int = ASSEMBLY_ROOMS) -> np.ndarray:
    """(rows, cols) mask of the ``count`` largest door-bounded rooms (or, with fewer rooms, network regions)."""
    labels, rooms = room_areas(plan)
    if len(rooms) < count:
        labels = build_network(plan).labels
        rooms = np.arange(labels.max() + 1)
    sizes = np.bincount(labels[labels >= 0].ravel(), minlength=labels.max() + 1)
    chosen = rooms[np.argsort(-sizes[rooms], kind="stable")[:count]]
    return np.isin(labels, chosen) & plan.free


def _rect_mask(plan: Floorplan, rect: tuple[float, float, float, float]) -> np.ndarray:
    """(rows, cols) mask of the free cells whose centres lie in a world rectangle."""
    x0, y0, x1, y1 = rect
    rows, cols = np.indices(plan.shape)
    xy = plan.cell_to_world(rows.ravel(), cols.ravel())
    inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    return inside.reshape(plan.shape) & plan.free


BUILT_IN = {
    ScenarioName.UNIFORM: Scenario(name=ScenarioName.UNIFORM.value),
    ScenarioName.ASSEMBLY: Scenario(name=ScenarioName.ASSEMBLY.value, assembly=True),
    ScenarioName.BLOCKED_EXIT: Scenario(name=ScenarioName.BLOCKED_EXIT.value, block_busiest_at_s=0.0),
    ScenarioName.BLOCKED_EXIT_LATE: Scenario(name=ScenarioName.BLOCKED_EXIT_LATE.value, block_busiest_at_s=LATE_FIRE_S),
}
"""The built-in scenarios by name."""


def load_scenario(text: str) -> Scenario:
    """A built-in scenario by name, or one read from a YAML file.

    Raises:
        ScenarioError: an unknown name, an unreadable file, or a malformed entry.
    """
    try:
        return BUILT_IN[ScenarioName(text)]
    except ValueError:
        pass
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml"):
        names = ", ".join(s.value for s in ScenarioName)
        raise ScenarioError(f"unknown scenario {text!r}; choose one of {names} or give a FILE.yaml")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ScenarioError(f"cannot read scenario file {path}: {err}") from None
    if not isinstance(data, dict) or set(data) - {"crowd", "hazards"}:
        raise ScenarioError(f"{path}: a scenario has the keys 'crowd' and 'hazards' only")
    rects = []
    for entry in data.get("crowd") or []:
        try:
            rect, share = tuple(float(v) for v in entry["rect"]), float(entry["share"])
        except (KeyError, TypeError, ValueError):
            raise ScenarioError(f"{path}: crowd entries are {{rect: [x0, y0, x1, y1], share: S}}, got {entry}") from None
        if len(rect) != 4 or not 0.0 <= share <= 1.0 or not np.isfinite(rect).all():
            raise ScenarioError(f"{path}: crowd entry {entry}: rect needs 4 finite numbers and share 0..1")
        rects.append((rect, share))
    if sum(s for _, s in rects) > 1.0 + 1e-9:
        raise ScenarioError(f"{path}: crowd shares add up to more than 1")
    hazards = data.get("hazards") or []
    if not all(isinstance(h, dict) and set(h) <= {"exit", "polygon", "start_s"} for h in hazards):
        raise ScenarioError(f"{path}: hazards are {{exit: NAME}} or {{polygon: [[x, y], ...]}}, each with an "
                            "optional start_s")
    return Scenario(name=path.stem, rects=tuple(rects), hazards=tuple(hazards))
