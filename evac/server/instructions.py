"""Turn-by-turn instructions from a route's waypoints, relative to where the person is looking."""

from __future__ import annotations

import math
from collections.abc import Sequence

MIN_LEG_M = 0.5
"""Legs shorter than this are left out of the instructions (no 'walk 0 m')."""
COMPASS = ("east", "north-east", "north", "north-west", "west", "south-west", "south", "south-east")


def turn_phrase(angle_deg: float) -> str:
    """Words for a change of direction; positive angles turn left (counter-clockwise)."""
    size = abs(angle_deg)
    side = "left" if angle_deg > 0 else "right"
    if size < 20:
        return "Go straight"
    if size < 60:
        return f"Bear {side}"
    if size < 135:
        return f"Turn {side}"
    return "Turn around"


def signed_angle_deg(from_deg: float, to_deg: float) -> float:
    """Smallest signed rotation from one heading to another, in [-180, 180)."""
    return (to_deg - from_deg + 180.0) % 360.0 - 180.0


def compass(direction_deg: float) -> str:
    """Map direction name (+y is north) of a heading in degrees counter-clockwise from +x."""
    return COMPASS[int(math.floor((direction_deg % 360.0) / 45.0 + 0.5)) % 8]


def route_instructions(waypoints: Sequence[Sequence[float]], *, heading_deg: float | None,
                       exit_name: str) -> list[str]:
    """Instructions along ``waypoints`` ending at exit ``exit_name``.

    Arguments:
        waypoints: (x, y) world metres, the first one at the person's position.
        heading_deg: where the person looks (degrees counter-clockwise from +x), None if unknown.
        exit_name: the exit the route leads to.

    Returns:
        One sentence per leg, then the arrival.
    """
    out = []
    previous = heading_deg
    for (x0, y0), (x1, y1) in zip(waypoints[:-1], waypoints[1:]):
        length = math.hypot(x1 - x0, y1 - y0)
        if length < MIN_LEG_M:
            continue
        direction = math.degrees(math.atan2(y1 - y0, x1 - x0))
        if previous is None:
            out.append(f"Walk {length:.0f} m towards {compass(direction)}")
        else:
            out.append(f"{turn_phrase(signed_angle_deg(previous, direction))} and walk {length:.0f} m")
        previous = direction
    out.append(f"Leave through exit {exit_name}" if out else f"You are at exit {exit_name}")
    return out
