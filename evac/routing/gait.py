"""Walking-speed limits: the SLIP gait bound and Weidmann's fundamental diagram.

The paper bounds every step of a simulated person by the maximum gait length of
a spring-loaded inverted pendulum (SLIP) walking model. For a SLIP walker with
leg length ``L0`` touching down at attack angle ``alpha0`` (from the ground) the
longest step is the chord between touch-down and lift-off, ``2 L0 cos(alpha0)``;
with ``f`` steps per second this bounds the speed at ``2 L0 cos(alpha0) f``.
Defaults (L0 = 0.9 m hip height, alpha0 = 68 deg, f = 1.9 Hz) give a 0.674 m
step and 1.28 m/s, within the range of adult walking measurements.

Local density slows people down through Weidmann's (1993) fundamental diagram
``v(rho) = v0 (1 - exp(-gamma (1/rho - 1/rho_max)))`` with gamma = 1.913 m^-2 and
rho_max = 5.4 m^-2, whose peak specific flow is about 1.2-1.3 persons/m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlipGait:
    """SLIP walking model parameters that bound each step.

    Attributes:
        leg_length_m: leg (hip) length L0.
        attack_angle_deg: leg angle to the ground at touch-down.
        step_frequency_hz: steps per second.
    """

    leg_length_m: float = 0.9
    attack_angle_deg: float = 68.0
    step_frequency_hz: float = 1.9

    @property
    def max_gait_length_m(self) -> float:
        """The longest step, the chord ``2 L0 cos(alpha0)``."""
        return 2.0 * self.leg_length_m * float(np.cos(np.radians(self.attack_angle_deg)))

    @property
    def max_speed_mps(self) -> float:
        """Speed bound: one maximal gait length per step."""
        return self.max_gait_length_m * self.step_frequency_hz


@dataclass(frozen=True)
class Weidmann:
    """Weidmann's speed-density relation.

    Attributes:
        free_speed_mps: v0, speed in an empty corridor.
        gamma: shape parameter (m^-2).
        jam_density: rho_max (persons/m^2) at which walking stops.
    """

    free_speed_mps: float = 1.34
    gamma: float = 1.913
    jam_density: float = 5.4

    def speed(self, density: np.ndarray) -> np.ndarray:
        """Walking speed (m/s) at local densities (persons/m^2); 0 at and above jam density."""
        rho = np.maximum(np.asarray(density, dtype=float), 1e-3)
        return np.maximum(self.free_speed_mps * (1.0 - np.exp(-self.gamma * (1.0 / rho - 1.0 / self.jam_density))), 0.0)

    def peak_specific_flow(self) -> float:
        """Maximum of ``rho v(rho)`` in persons/m/s (the capacity of a unit width)."""
        rho = np.linspace(0.05, self.jam_density, 2000)
        return float((rho * self.speed(rho)).max())


MAX_WALK_SPEED_MPS = SlipGait().max_speed_mps
"""The free walking speed bound of the default SLIP gait (1.28 m/s)."""
SPECIFIC_FLOW = 1.3
"""Capacity of a unit width of door or corridor, persons per metre per second: the upper end of the
1.2-1.3 range above (Weidmann's peak is 1.22), so the network bound does not undercut a faster door."""
MAX_SPECIFIC_FLOW = 1.7
"""The highest flow per metre of opening either engine reaches, persons per metre per second, rounded up:
the own simulator passes 1.64 through a 1 m opening (1.50 through 2 m, 1.27 through 4 m; the door-flow
measurement of docs/results/simulation.md), JuPedSim 1.2-1.5 at busy 2 m exits. The lower bound
(:mod:`evac.routing.bound`) uses it so that neither engine can beat the bound."""
