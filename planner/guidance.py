"""Autopilot references from the flow (paper Sec. 3.4, Eq. 25–26).

The direction of u is the velocity-vector reference; the autopilot holds the
indicated airspeed, so only heading and vertical rate are commanded.

Before the flight's start line (a real autopilot's take-off ends behind the
scenario's start) the reference is the start-track follower's instead
(`approach_reference`), so the field takes over where the scenario begins.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def reference(
    u: Sequence[float] | NDArray[np.float64],
    airspeed_mps: float = 22.0,
    vrate_limit_mps: float = 3.3,
) -> tuple[float, float]:
    """Heading and vertical-rate command for the flow velocity ``u`` (ENU).

    heading_rad = atan2(u1, u2), clockwise from North, in [0, 2π)      (Eq. 25)
    vrate_mps   = airspeed · u3 / |u|, saturated to ±vrate_limit       (Eq. 26)

    Raises:
        ValueError: u is not three finite numbers, or is zero (a stagnation
            point has no direction to follow).
    """
    vec = np.asarray(u, dtype=float).reshape(-1)
    # scalar finiteness test: this runs at every guidance step, and np.all(np.isfinite()) costs more than the rest
    if vec.shape != (3,) or not (math.isfinite(vec[0]) and math.isfinite(vec[1]) and math.isfinite(vec[2])):
        raise ValueError(f"u must be three finite numbers, got {u!r}")
    norm = math.sqrt(float(vec @ vec))
    if norm == 0.0:
        raise ValueError("u is zero (stagnation point): no direction to follow")
    if not (math.isfinite(airspeed_mps) and airspeed_mps > 0.0):
        raise ValueError(f"airspeed_mps must be positive, got {airspeed_mps!r}")
    if not (math.isfinite(vrate_limit_mps) and vrate_limit_mps >= 0.0):
        raise ValueError(f"vrate_limit_mps must be >= 0, got {vrate_limit_mps!r}")
    heading = math.atan2(vec[0], vec[1]) % (2.0 * math.pi)
    vrate = airspeed_mps * vec[2] / norm
    return heading, max(-vrate_limit_mps, min(vrate_limit_mps, vrate))


GLIDE_TAU_S = 10.0
"""How fast a height above the glide cone is flown off (33 m above asks the 3.3 m/s limit)."""


def glide_excess_m(position: Sequence[float] | NDArray[np.float64], goal: Sequence[float], gradient: float,
                   until_m: float = 0.0) -> float:
    """Height of ``position`` above the glide cone that reaches ``goal`` (height
    above the goal at most ``gradient`` times the horizontal distance to it);
    0 below the cone and within ``until_m`` of the goal horizontally."""
    distance = math.hypot(float(position[0]) - float(goal[0]), float(position[1]) - float(goal[1]))
    if distance < until_m:
        return 0.0
    return max(float(position[2]) - float(goal[2]) - gradient * distance, 0.0)


def glide_limited_vrate(position: Sequence[float] | NDArray[np.float64], goal: Sequence[float], vrate_mps: float,
                        gradient: float, floor_m: float, vrate_limit_mps: float = 3.3, until_m: float = 0.0) -> float:
    """The field's vertical rate, made to descend where the aircraft is above the
    glide cone that reaches the goal (`glide_excess_m`). Above the cone the rate
    is at most -(excess / τ) within the limit, and never takes the aircraft below
    ``floor_m`` faster than (height above the floor) / τ; within ``until_m`` of
    the goal the field's rate stands (its sink brings the aircraft in).

    Why: the field's sink pulls down only near the goal, so an aircraft that
    climbed over tall obstacles (or in an escape) arrives high and spirals
    down at the vertical-rate limit; in `panelnav eval` most timeouts passed
    right over the goal 100-700 m above it."""
    excess = glide_excess_m(position, goal, gradient, until_m)
    z = float(position[2])
    if excess <= 0.0 or z <= floor_m:
        return vrate_mps
    descend = min(vrate_limit_mps, excess / GLIDE_TAU_S, (z - floor_m) / GLIDE_TAU_S)
    return min(vrate_mps, -descend)


APPROACH_LOOKAHEAD_M = 200.0
"""The start-track follower's lookahead: a 200 m offset is met at 45°, a small one flown out gently."""
APPROACH_ALTITUDE_TAU_S = 10.0
"""The start-track follower's altitude time constant (10 m low asks 1 m/s, within the limit)."""


def start_line_distance(position: Sequence[float] | NDArray[np.float64], start: Sequence[float],
                        start_heading_rad: float) -> tuple[float, float]:
    """(along, across) of ``position`` in the start's frame: metres past the start
    line along the start heading (negative: before it) and to the right of its track."""
    de, dn = float(position[0]) - float(start[0]), float(position[1]) - float(start[1])
    s, c = math.sin(start_heading_rad), math.cos(start_heading_rad)
    return de * s + dn * c, de * c - dn * s


def approach_reference(position: Sequence[float] | NDArray[np.float64], start: Sequence[float],
                       start_heading_rad: float, vrate_limit_mps: float = 3.3) -> tuple[float, float]:
    """Heading and vertical rate that bring an aircraft onto the start's track at
    the start's altitude, before its start line (an autopilot's take-off ends
    behind it): heading = start heading − atan(across / lookahead), vertical
    rate = (start altitude − altitude) / τ within ±limit."""
    _, across = start_line_distance(position, start, start_heading_rad)
    heading = (start_heading_rad - math.atan2(across, APPROACH_LOOKAHEAD_M)) % (2.0 * math.pi)
    vrate = (float(start[2]) - float(position[2])) / APPROACH_ALTITUDE_TAU_S
    return heading, max(-vrate_limit_mps, min(vrate_limit_mps, vrate))
