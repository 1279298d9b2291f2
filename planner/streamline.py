"""Streamlines of the field: the ideal path a particle following u would fly.

Used to check the field's physics (a particle from the start reaches the goal
without entering an obstacle) and to draw it; the simulated aircraft, with its
turn radius and lags, is a different matter (sim_vehicle).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.field import PotentialField

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Streamline:
    """A traced path: positions (n, 3) at times (n,), and whether it reached the goal."""

    positions: FloatArray
    times: FloatArray
    reached_goal: bool

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))


def trace(
    field: PotentialField,
    start: Sequence[float] | FloatArray | None = None,
    speed_mps: float = 22.0,
    dt_s: float = 0.25,
    goal_radius_m: float = 5.0,
    max_time_s: float | None = None,
) -> Streamline:
    """Move a particle along u/|u| at ``speed_mps`` (classical RK4, fixed step).

    Stops when the path passes within ``goal_radius_m`` of the goal, when u
    vanishes or is not finite (a stagnation point), or after ``max_time_s``
    (default: five times the straight-line flight time), so it always ends.
    """
    x = np.array(field.start if start is None else start, dtype=float)
    goal = field.goal
    if max_time_s is None:
        max_time_s = 5.0 * float(np.linalg.norm(goal - x)) / speed_mps
    n_steps = int(np.ceil(max_time_s / dt_s))

    def direction(p: FloatArray) -> FloatArray | None:
        u = field.velocity(p)[0]
        norm = float(np.linalg.norm(u))
        if not np.isfinite(norm) or norm == 0.0:
            return None
        return u * (speed_mps / norm)

    positions = [x.copy()]
    reached = bool(np.linalg.norm(x - goal) <= goal_radius_m)
    for _ in range(n_steps):
        if reached:
            break
        k1 = direction(x)
        k2 = None if k1 is None else direction(x + 0.5 * dt_s * k1)
        k3 = None if k2 is None else direction(x + 0.5 * dt_s * k2)
        k4 = None if k3 is None else direction(x + dt_s * k3)
        if k4 is None:
            break
        x_new = x + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        reached = _segment_distance(x, x_new, goal) <= goal_radius_m
        x = x_new
        positions.append(x.copy())
    pos = np.array(positions)
    return Streamline(pos, dt_s * np.arange(len(pos)), reached)


def _segment_distance(a: FloatArray, b: FloatArray, p: FloatArray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0.0 else min(max(float((p - a) @ ab) / denom, 0.0), 1.0)
    return float(np.linalg.norm(a + t * ab - p))
