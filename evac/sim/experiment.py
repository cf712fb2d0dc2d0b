"""Egress experiments: many seeded trials per strategy, confidence intervals, remaining-people curves.

Trial k of an experiment with seed S samples its start positions with seed
``S + k``, so every strategy and both engines see the same crowds.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from evac.core.progress import progress_bar
from evac.floorplan.model import Floorplan
from evac.routing.grid import GridGraph
from evac.sim.crowd import CrowdSim, EgressRecord
from evac.routing.field import walking_fields
from evac.routing.hazards import HazardBook
from evac.routing.bound import lower_bound_s as bound_s
from evac.routing.network import FloorNetwork, closed_parts
from evac.routing.policy import make_policy
from evac.sim.scenario import BUILT_IN, Scenario, ScenarioName

CONFIDENCE = 0.98
CURVE_STEP_S = 1.0


class Engine(str, enum.Enum):
    """Which simulator runs the trials."""

    OWN = "own"
    JUPEDSIM = "jupedsim"


@dataclass
class Experiment:
    """The trials of one strategy on one floor at one crowd size.

    Attributes:
        floorplan, strategy, engine: what was run.
        agents: people per trial.
        scenario: the scenario's name (:mod:`evac.sim.scenario`).
        egress_s: total egress time of each trial.
        exit_times: (trials, agents) each person's exit time.
        lower_bound_s: each trial's lower bound (:func:`evac.routing.bound.lower_bound_s`).
        free_walk_s: each trial's farthest walk to the nearest exit at the gait bound, alone.
        wall_seconds: computing time of all trials.
    """

    floorplan: str
    strategy: str
    engine: str
    agents: int
    scenario: str = ScenarioName.UNIFORM.value
    egress_s: list[float] = field(default_factory=list)
    exit_times: list[np.ndarray] = field(default_factory=list)
    lower_bound_s: list[float] = field(default_factory=list)
    free_walk_s: list[float] = field(default_factory=list)
    wall_seconds: float = 0.0

    @property
    def trials(self) -> int:
        """Number of trials run."""
        return len(self.egress_s)

    @property
    def finished(self) -> list[bool]:
        """Per trial: did everyone get out?"""
        return [bool(np.isfinite(t).all()) for t in self.exit_times]

    def summary(self) -> dict:
        """The issue's ``summary.json`` record."""
        mean, (lo, hi) = mean_ci(self.egress_s)
        return {"floorplan": self.floorplan, "scenario": self.scenario, "strategy": self.strategy,
                "engine": self.engine, "agents": self.agents, "trials": self.trials, "egress_s": [round(e, 2) for e in self.egress_s],
                "mean_egress_s": round(mean, 2), "ci98_s": [round(lo, 2), round(hi, 2)],
                "wall_seconds": round(self.wall_seconds, 2)}


def mean_ci(values: list[float], *, confidence: float = CONFIDENCE) -> tuple[float, tuple[float, float]]:
    """Mean and Student-t confidence interval of the mean (a point interval for one value)."""
    data = np.asarray(values, dtype=float)
    mean = float(data.mean())
    if len(data) < 2:
        return mean, (mean, mean)
    half = float(stats.t.ppf(0.5 + confidence / 2, len(data) - 1) * data.std(ddof=1) / np.sqrt(len(data)))
    return mean, (mean - half, mean + half)


@dataclass(frozen=True)
class Paired:
    """A strategy against a baseline on the same crowds (trial by trial).

    Attributes:
        trials: crowds both finished.
        mean_diff_s: mean of (strategy - baseline) egress times.
        ci98_s: Student-t 98 % interval of that mean.
        p_value: two-sided paired t-test.
        change_pct: mean_diff_s over the baseline's mean, in percent.
    """

    trials: int
    mean_diff_s: float
    ci98_s: tuple[float, float]
    p_value: float
    change_pct: float

    def record(self) -> dict:
        """JSON-ready fields."""
        return {"paired_trials": self.trials, "paired_diff_s": round(self.mean_diff_s, 2),
                "paired_ci98_s": [round(v, 2) for v in self.ci98_s], "paired_p": float(f"{self.p_value:.3g}"),
                "vs_baseline_pct": round(self.change_pct, 1)}


def paired(strategy: "Experiment", baseline: "Experiment") -> Paired:
    """Paired comparison of per-trial egress times on the same crowds; crowds that either left
    someone inside are left out."""
    a, b = np.asarray(strategy.egress_s), np.asarray(baseline.egress_s)
    both = np.asarray(strategy.finished) & np.asarray(baseline.finished)
    diff = a[both] - b[both]
    mean, ci = mean_ci(diff.tolist())
    p = float(stats.ttest_rel(a[both], b[both]).pvalue) if len(diff) > 1 and diff.std() > 0 else 1.0
    return Paired(trials=int(both.sum()), mean_diff_s=mean, ci98_s=ci, p_value=p,
                  change_pct=100.0 * mean / float(b[both].mean()))


def remaining_curve(exit_times: list[np.ndarray], *, confidence: float = CONFIDENCE) -> np.ndarray:
    """(T, 4) rows ``time, mean remaining, band lo, band hi`` over trials.

    The band holds the central ``confidence`` share of the trials at each time
    (1st to 99th percentile for 98 %).
    """
    finite = np.concatenate([t[np.isfinite(t)] for t in exit_times])
    times = np.arange(0.0, float(finite.max()) + 2 * CURVE_STEP_S, CURVE_STEP_S)
    remaining = np.stack([(t[None, :] > times[:, None]).sum(axis=1) for t in exit_times])
    tail = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(remaining, [tail, 100 - tail], axis=0)
    return np.column_stack([times, remaining.mean(axis=0), lo, hi])


def run_trial(engine: Engine, sim: CrowdSim, starts: np.ndarray, strategy_name: str,
              network: FloorNetwork, *, hazards: HazardBook | None = None) -> EgressRecord:
    """One evacuation of the crowd at ``starts`` by ``engine`` under the scenario's ``hazards``."""
    policy = make_policy(strategy_name, sim.graph, network=network)
    if engine is Engine.JUPEDSIM:
        from evac.sim.jps import run_jupedsim

        return run_jupedsim(sim.graph.plan, starts, policy, crowd=sim.config, hazards=hazards)
    return sim.run(starts, policy, hazards=hazards)


def free_walk_s(graph: GridGraph, starts: np.ndarray, *, speed_mps: float) -> float:
    """How long the person farthest from every exit needs to walk to the nearest one alone.

    No strategy gets everyone out sooner (up to the 8-connected grid path being at most
    8 % longer than the straight-line shortest path).
    """
    return float(walking_fields(graph).cost[:, graph.node_at(starts)].min(axis=0).max() / speed_mps)


def trial_starts(plan: Floorplan, agents: int, seed: int, trials: int,
                 scenario: Scenario = BUILT_IN[ScenarioName.UNIFORM]) -> list[np.ndarray]:
    """Start positions of every trial (seed + k for trial k)."""
    return [scenario.starts(plan, agents, np.random.default_rng(seed + k)) for k in range(trials)]


def lower_bound_s(network: FloorNetwork, graph: GridGraph, starts: np.ndarray, hazards: HazardBook | None) -> float:
    """The lower bound (:func:`evac.routing.bound.lower_bound_s`) of a crowd, without the exits and areas
    closed from t = 0."""
    if hazards is None:
        return bound_s(graph, network, starts)
    closure = hazards.closure(0.0)
    closed = closed_parts(network, closure.closed_exits, graph.node_xy(np.arange(graph.nodes)), closure.blocked)
    return bound_s(graph, network, starts, closed_exits=closure.closed_exits, closed=closed)


def run_experiment(graph: GridGraph, network: FloorNetwork, strategy_name: str, *, engine: Engine,
                   agents: int, trials: int, seed: int, bounds: list[float] | None = None,
                   scenario: Scenario = BUILT_IN[ScenarioName.UNIFORM], progress: bool = True) -> Experiment:
    """All trials of one strategy.

    Arguments:
        graph, network: the floor's grid graph and network model.
        strategy_name: a :class:`evac.routing.policy.PolicyName` value.
        engine: which simulator.
        agents, trials, seed: crowd size, number of trials, base seed.
        bounds: per-trial lower bounds already computed for these crowds (else computed here).
        scenario: where the crowd starts and which hazards start when.
        progress: a progress bar on stderr (drawn only on a terminal, see :mod:`evac.core.progress`).
    """
    plan = graph.plan
    sim = CrowdSim(graph)
    result = Experiment(floorplan=str(plan.source or plan.name), strategy=strategy_name, engine=engine.value,
                        agents=agents, scenario=scenario.name)
    started = time.perf_counter()
    crowds = trial_starts(plan, agents, seed, trials, scenario)
    books = [scenario.hazard_book(graph, starts) for starts in crowds]
    label = f"{plan.name} {scenario.name} {strategy_name} {engine.value} n={agents}"
    for starts, book in progress_bar(list(zip(crowds, books)), show=progress, desc=label, leave=False):
        record = run_trial(engine, sim, starts, strategy_name, network, hazards=book)
        result.egress_s.append(min(record.egress_s, sim.config.max_time_s))  # capped if someone never got out
        result.exit_times.append(record.exit_time_s)
    result.wall_seconds = time.perf_counter() - started
    result.lower_bound_s = bounds if bounds is not None else [lower_bound_s(network, graph, s, b)
                                                              for s, b in zip(crowds, books)]
    result.free_walk_s = [round(free_walk_s(graph, s, speed_mps=sim.config.max_speed_mps), 2) for s in crowds]
    return result
