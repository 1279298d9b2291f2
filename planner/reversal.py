"""Which way to turn when the field reverses the reference.

In front of a wall the flow stagnates and turns back: the reference swings
to nearly behind the aircraft, and an autopilot turns the short way, which at
180° is decided by round-off. Two aircraft that differ a little (a
simulator, ArduPlane SITL) then turn to opposite sides and take different
ways round (paper set 3: one through the gap, one into the closed end and a
loop back). Where the reference jumps to behind the aircraft, the turn
direction is a decision, so it is made once, from the geometry: round the
nearer end of the wall ahead, a tie (a wall seen as far to either side) to
the convention's side, and held until the reference is within a quarter turn
on that side. Where the reference swung round on one side (the aircraft is
off the stagnation line, and the flow knows which way round), that side is
held: a tie turned against such a swing took a start 3 m east of paper-3's
line into the west wall, which the map did not hold yet.

Only a leg's first reversal is decided so. That is the knife edge: a wall
first met dead ahead, seen as far to either side. Later reversals come from
the map changing in a pocket the aircraft is already turning in, where the
flow's side carries what the map has learnt since, and a latch fights it
(measured: on paper-2, started 6 m west of the track, latching every
reversal turned the aircraft into the west wall).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.obstacles import Box

FloatArray = NDArray[np.float64]


def wall_ahead(boxes: Sequence[Box], position: FloatArray, heading_rad: float, margin_m: float,
               reach_m: float) -> tuple[list[int], float, float]:
    """The wall the track ahead meets: the indices of the nearest box (grown by
    ``margin_m``) that the track meets within ``reach_m``, together with the
    boxes that continue it sideways (map pieces of one face), and the wall's
    lateral extent (left and right of the track, metres, right positive);
    ``([], 0, 0)`` if the track meets none."""
    fwd = np.array([math.sin(heading_rad), math.cos(heading_rad)])
    right = np.array([fwd[1], -fwd[0]])
    spans = []  # (distance ahead of the nearest corner, lateral min, lateral max) per box
    for b in boxes:
        corners = b.vertices()[:4, :2] - np.asarray(position[:2], dtype=float)
        ahead, side = corners @ fwd, corners @ right
        spans.append((float(ahead.min()) - margin_m, float(ahead.max()) + margin_m,
                      float(side.min()) - margin_m, float(side.max()) + margin_m))
    hit = [k for k, (a0, a1, s0, s1) in enumerate(spans) if s0 <= 0.0 <= s1 and a1 >= 0.0 and a0 <= reach_m]
    if not hit:
        return [], 0.0, 0.0
    first = min(hit, key=lambda k: max(spans[k][0], 0.0))
    near, far = spans[first][0], spans[first][1]
    lo, hi = spans[first][2], spans[first][3]
    wall = {first}
    grown = True
    while grown:  # pieces that overlap the wall sideways and stand at about its distance
        grown = False
        for k, (a0, a1, s0, s1) in enumerate(spans):
            if not (a0 <= far and a1 >= near and s0 <= hi and s1 >= lo):
                continue
            wall.add(k)
            if s0 < lo or s1 > hi:
                lo, hi, grown = min(lo, s0), max(hi, s1), True
    return sorted(wall), lo, hi


def nearer_end(boxes: Sequence[Box], position: FloatArray, heading_rad: float, margin_m: float,
               reach_m: float, tie_m: float = 0.0, tie_side: int = -1) -> int:
    """+1 (turn right) or -1 (turn left): the side on which the wall ahead
    (`wall_ahead`) ends sooner; 0 if the track meets none. Ends within
    ``tie_m`` of each other are a tie, and a tie turns to ``tie_side`` (+1
    right, -1 left): the range finder sees a wall it flies straight at as far
    to either side, so a wall first seen ahead is nearly always a tie, and
    round-off must not decide it."""
    wall, lo, hi = wall_ahead(boxes, position, heading_rad, margin_m, reach_m)
    if not wall:
        return 0
    if hi < -lo - tie_m:
        return 1
    if -lo < hi - tie_m:
        return -1
    return tie_side


SWUNG_RAD = math.radians(30.0)
"""a reference this far off the heading the step before a reversal, on the same side, swung round: the
flow's side stands (a start 3 m east of paper-3's line swung east, and a tie turned right hit the west wall)"""


class ReversalTurn:
    """The latched turn direction through a reversal of the reference.

    Latched when the reference is more than ``onset_rad`` off the heading: on
    the side it swung round on (``SWUNG_RAD`` off the step before, the same
    way), else, after a jump, by `nearer_end` when a wall is ahead (none
    ahead: not latched, the field's reference flies). While latched, the
    commanded heading is at most a quarter turn ahead on the latched side, so
    any autopilot turns that way; released once the reference is within a
    quarter turn on that side (or on the other side: the field has changed
    its mind). At most once a leg (`rearm` starts the next): a swing latches
    the leg's turn too, with or without a wall ahead, and then holds the side
    the field chose anyway."""

    def __init__(self, onset_rad: float, tie_m: float = 0.0, tie_side: int = -1, margin_m: float = 0.0,
                 reach_m: float = 500.0) -> None:
        """``margin_m``: how much the boxes are grown to find the wall ahead (the
        wingspan); ``reach_m``: how far ahead a wall counts (`nearer_end`)."""
        if tie_side not in (-1, 1):
            raise ValueError(f"tie_side must be -1 (left) or +1 (right), got {tie_side!r}")
        self.onset_rad = onset_rad
        self.tie_m = tie_m
        self.tie_side = tie_side
        self.margin_m = margin_m
        self.reach_m = reach_m
        self.used = False  # a leg's first reversal only: see the module docstring
        self.sign = 0
        self._last_error: float | None = None  # the reference's offset from the heading at the step before

    def rearm(self) -> None:
        """A new leg: its first reversal is decided again."""
        self.used = False
        self.sign = 0
        self._last_error = None

    def heading(self, reference_rad: float, heading_rad: float, boxes: Sequence[Box], position: FloatArray) -> float:
        """The heading to command for the field's ``reference_rad``."""
        if self.onset_rad <= 0.0:
            return reference_rad
        error = math.remainder(reference_rad - heading_rad, 2.0 * math.pi)
        last, self._last_error = self._last_error, error
        if not self.sign and abs(error) > self.onset_rad and not self.used:
            if last is not None and abs(last) >= SWUNG_RAD and last * error > 0.0:
                # the reference came round on one side: the flow has a side, and it is kept
                self.sign = 1 if error > 0.0 else -1
            else:  # it jumped to behind the aircraft: the side is a decision
                self.sign = nearer_end(boxes, position, heading_rad, self.margin_m, self.reach_m, self.tie_m,
                                       self.tie_side)
            self.used = bool(self.sign)
        if not self.sign:
            return reference_rad
        along = (self.sign * (reference_rad - heading_rad)) % (2.0 * math.pi)  # the way to go on the latched side
        if along <= 0.5 * math.pi or along >= 1.5 * math.pi:
            self.sign = 0
            return reference_rad
        return (heading_rad + self.sign * 0.5 * math.pi) % (2.0 * math.pi)
