"""Climbing out of a dead end (paper Sec. 4.1, set 2, Figs. 15–16).

Where the field reverses the reference in front of a wall the aircraft can
climb over but not in the distance left, the paper's aircraft "needs to turn
back, always ascending, before facing the obstacle again, now at a
convenient altitude". The field alone does that too, but which way out it
takes is decided by where in its climbing turns it happens to be when it is
high enough: paper-2's pocket was left over the west wall, the east wall or
the cross wall from starts 30 m and 6° apart, and ArduPlane SITL (which
turns at 0.72 of its bank's rate) took yet another. So the way out is made a
decision: at the leg's first reversal, if the wall ahead shows a top the
range finder has seen on each of its pieces, and that top is within
``ceiling_m``, the aircraft
circles climbing at the vertical-rate limit, on the reversal's side, on a
circle sized for a slow-turning airframe and laid over ground the range
finder has swept, clear of the known boxes (`loiter_centre`), until it is
above every box between it and the goal, and level from there until it
faces the goal; then it flies straight over the wall, and on at the goal
descending at the limit while it is too high to reach it otherwise (the
paper's "loiter-like maneuver ... to descend", turning about the goal if
need be); then the field flies again. What it does is noted in ``notes``,
which the planner publishes as events.

A wall whose top has not been seen (paper-3's 1,000 m walls, taller than
the range finder's view) is not climbed: the field goes round or back, as
before. The safety monitor still checks every command of the circle.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.obstacles import Box

FloatArray = NDArray[np.float64]

FACING_RAD = math.radians(30.0)
"""the circle is left within this of the bearing to the goal: the field then starts from above the wall,
facing the way over it"""
MAX_CORRECTION_RAD = math.radians(60.0)  # the circle's tracking law turns at most this far off its tangent
TRACKING_GAIN = 6.0
"""the tangent is turned by atan(gain · radial error / radius): at 2, ArduPlane SITL's heading loop settled 43 m
outside a 147 m circle, and paper-2's east wall was then near enough for the monitor's escape to climb over it"""
CENTRES_AHEAD = (0.0, -0.25, -0.5, -0.75, -1.0, -1.5)  # candidate centres: along the heading, in radii
CENTRES_SIDE = (-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0)  # and across it (right positive)
CIRCLE_POINTS = 36  # where a candidate circle is checked against the swept ground
CIRCLE_TURN_RADII = 1.2  # the circle's radius, in the slow airframe's turn radii (`mission.dead_end_radius`)
ENTRY_STEP_M = 5.0  # the entry's check: a point of the way onto the circle every this far
CIRCLE_CLEAR_MARGINS = 3.0
"""the circle keeps this many margins from the known boxes' footprints: ArduPlane SITL's heading loop flies up to
45 m outside it, and at twice the margin a circle beside the track came within 30 m of the cross wall while climbing
to its top, and the monitor's escapes pushed it over the side wall"""


def _footprint(box: Box) -> shapely.Polygon:
    return shapely.Polygon(box.vertices()[:4, :2])


def loiter_heading(position: FloatArray, centre: FloatArray, radius_m: float, sign: int) -> float:
    """The heading that flies the circle of ``radius_m`` round ``centre``,
    clockwise seen from above for ``sign`` +1 (turning right), anticlockwise
    for -1: the tangent, turned towards the circle by the radial error
    (at most `MAX_CORRECTION_RAD`)."""
    dx, dy = float(position[0]) - float(centre[0]), float(position[1]) - float(centre[1])
    radial = math.atan2(dx, dy)  # the bearing from the centre to the aircraft
    error = TRACKING_GAIN * (math.hypot(dx, dy) - radius_m) / radius_m
    correction = max(-MAX_CORRECTION_RAD, min(MAX_CORRECTION_RAD, math.atan(error)))
    return (radial + sign * (0.5 * math.pi + correction)) % (2.0 * math.pi)


def circle_heading(position: FloatArray, heading_rad: float, centre: FloatArray, radius_m: float,
                   sign: int) -> float:
    """What the circle commands: `loiter_heading`, but never a turn against the
    circle's way by more than `FACING_RAD` (from inside the circle, facing
    away from its way, the law would turn the aircraft back the short way)."""
    heading = loiter_heading(position, centre, radius_m, sign)
    if sign * math.remainder(heading - heading_rad, 2.0 * math.pi) < -FACING_RAD:
        heading = (heading_rad + sign * 0.5 * math.pi) % (2.0 * math.pi)  # keep turning the circle's way
    return heading


def entry_path(position: FloatArray, heading_rad: float, centre: FloatArray, radius_m: float, sign: int,
               turn_radius_m: float, step_m: float = ENTRY_STEP_M) -> FloatArray:
    """Where the aircraft goes from ``position`` and ``heading_rad`` while it
    follows `circle_heading` turning no tighter than ``turn_radius_m``: a lap
    of the circle and half a turn more (the way onto it), one point every
    ``step_m``. The circle itself keeping clear says nothing of this way: at
    `panelnav eval` seed 1593 the aircraft began 0.8 radii from the centre,
    facing away from the circle's way, and its turn onto the circle took it
    from 137 m to 76 m of a wall it was flying at, past any escape."""
    n = math.ceil((2.0 * math.pi * radius_m + math.pi * turn_radius_m) / step_m)
    most = step_m / turn_radius_m  # the largest heading change in one step
    x, y, h = float(position[0]), float(position[1]), float(heading_rad)
    path = np.empty((n, 2))
    for k in range(n):
        turn = math.remainder(circle_heading((x, y), h, centre, radius_m, sign) - h, 2.0 * math.pi)
        h += max(-most, min(most, turn))
        x, y = x + step_m * math.sin(h), y + step_m * math.cos(h)
        path[k] = x, y
    return path


def loiter_centre(boxes: Sequence[Box], position: FloatArray, heading_rad: float, radius_m: float,
                  clear_m: float, swept: Callable[[FloatArray], NDArray[np.bool_]] | None = None, *,
                  sign: int = 0, turn_radius_m: float = 0.0, entry_m: float = 0.0) -> FloatArray | None:
    """The centre, of a few beside and behind the aircraft (`CENTRES_AHEAD`,
    `CENTRES_SIDE`, in radii), whose circle keeps ``clear_m`` from the boxes'
    footprints and lies most over ground the range finder has ``swept`` (in
    tenths of the circle): what it has not looked at may hold a wall, and at
    a wall first met the map knows only that one (paper-2's side walls were
    not mapped yet, and a circle beside the track reached over the west
    one). Of those alike, the nearest the aircraft, so near the wall, whose
    top the fan then sees as the aircraft climbs. With a ``sign`` and a
    ``turn_radius_m``, only a circle whose `entry_path` (turning ``sign``'s
    way) keeps ``entry_m`` from the footprints too. None if no circle
    qualifies: then none is flown."""
    fwd = np.array([math.sin(heading_rad), math.cos(heading_rad)])
    right = np.array([fwd[1], -fwd[0]])
    here = np.asarray(position[:2], dtype=float)
    shapes = [_footprint(b) for b in boxes]
    around = np.linspace(0.0, 2.0 * math.pi, CIRCLE_POINTS, endpoint=False)
    ring = radius_m * np.column_stack((np.sin(around), np.cos(around)))
    ranked: list[tuple[float, float, FloatArray]] = []
    for a in CENTRES_AHEAD:
        for s in CENTRES_SIDE:
            centre = here + radius_m * (a * fwd + s * right)
            point = shapely.Point(centre)
            if min((p.distance(point) for p in shapes), default=math.inf) - radius_m < clear_m:
                continue
            looked = float(np.mean(swept(centre + ring))) if swept is not None else 1.0
            ranked.append((round(10.0 * looked), -math.hypot(a, s), centre))
    ranked.sort(key=lambda r: r[:2], reverse=True)  # stable: of equals, the first in the candidates' order
    for _, _, centre in ranked:  # the entry is checked in order of preference: mostly the first is taken
        if not sign or turn_radius_m <= 0.0 or not shapes:
            return centre
        points = shapely.points(entry_path(here, heading_rad, centre, radius_m, sign, turn_radius_m))
        if min(float(shapely.distance(p, points).min()) for p in shapes) >= entry_m:
            return centre
    return None


def in_the_way(boxes: Sequence[Box], position: FloatArray, goal: FloatArray, half_width_m: float,
               reach_m: float, seen_tops: Mapping[Box, float] | None = None) -> tuple[float, float, float]:
    """(tallest, farthest, highest seen): of ``boxes`` whose footprint comes within
    ``half_width_m`` of the straight way from ``position`` towards ``goal`` (its
    first ``reach_m``), the tallest height, how far along the way the last of
    them ends, and the tallest by its seen top where ``seen_tops`` has one (a
    piece held at the top of the fan's view whose top was seen elsewhere on
    it); (0, 0, 0) if none."""
    here = np.asarray(position[:2], dtype=float)
    way = np.asarray(goal[:2], dtype=float) - here
    length = math.hypot(float(way[0]), float(way[1]))
    if length <= 0.0:
        return 0.0, 0.0, 0.0
    along = way / length
    line = shapely.LineString([here, here + along * min(length, reach_m)])
    tallest = farthest = seen = 0.0
    for b in boxes:
        if _footprint(b).distance(line) <= half_width_m:
            tallest = max(tallest, b.height)
            seen = max(seen, (seen_tops or {}).get(b, b.height))
            farthest = max(farthest, float(((b.vertices()[:4, :2] - here) @ along).max()))
    return tallest, farthest, seen


class DeadEndClimb:
    """The climbing circle out of a dead end (see the module docstring)."""

    def __init__(self, ceiling_m: float, margin_m: float, max_s: float, reach_m: float,
                 descent_slope: float = 0.0) -> None:
        """``ceiling_m``: the highest wall top (plus ``margin_m``) worth climbing
        over; ``margin_m``: over the tops in the way when the circle is left;
        ``max_s``: the longest the circle is flown; ``reach_m``: how far along the
        way to the goal a box counts as in the way; ``descent_slope``: the
        steepest the aircraft descends (vertical-rate limit / airspeed; 0: the
        field descends after the wall as it will)."""
        self.ceiling_m = ceiling_m
        self.descent_slope = descent_slope
        self.margin_m = margin_m
        self.max_s = max_s
        self.reach_m = reach_m
        self.used = False  # once a leg, at its first reversal
        self.active = False
        self.centre = np.zeros(2)
        self.radius_m = 0.0
        self.sign = 0
        self.t0 = 0.0
        self.crossing: tuple[FloatArray, float, float] | None = None
        """(where the circle was left, how far the boxes in the way reach then, how far the straight may go)"""
        self.notes: collections.deque[str] = collections.deque()  # what it did, for the planner's events

    def rearm(self) -> None:
        """A new leg: its first reversal may start a climb out again."""
        self.used = False
        self.active = False
        self.crossing = None

    def consider(self, t: float, wall: Sequence[Box], boxes: Sequence[Box], seen_tops: Mapping[Box, float],
                 position: FloatArray, heading_rad: float, sign: int, radius_m: float,
                 swept: Callable[[FloatArray], NDArray[np.bool_]] | None = None,
                 turn_radius_m: float | None = None) -> bool:
        """At a leg's first reversal (turning to ``sign``): start the circle if every
        piece of the ``wall`` ahead shows a seen top, the highest within reach of
        the ceiling, and a circle can be placed (`loiter_centre`, ``swept`` the
        map's) that keeps clear and whose way in, turning no tighter than
        ``turn_radius_m`` (default: ``radius_m`` / `CIRCLE_TURN_RADII`), keeps
        the margin. True if started. (Measured: with any piece's seen top
        enough, `panelnav eval` seed 24 climbed a wall one low box of which was
        seen, round and round to 874 m after pieces held at 500-770 m, and timed
        out.)"""
        if self.used or not sign or self.ceiling_m <= 0.0:
            return False
        self.used = True
        seen = [seen_tops.get(b, 0.0) for b in wall]
        if not seen or min(seen) <= 0.0 or max(seen) + self.margin_m > self.ceiling_m:
            return False  # a piece of it whose top no beam has passed over may be any height
        if max(seen) + self.margin_m <= position[2]:
            return False  # a wall the aircraft is above already is not what turned it back
        turn = radius_m / CIRCLE_TURN_RADII if turn_radius_m is None else turn_radius_m
        centre = loiter_centre(boxes, position, heading_rad, radius_m, CIRCLE_CLEAR_MARGINS * self.margin_m, swept,
                               sign=sign, turn_radius_m=turn, entry_m=self.margin_m)
        if centre is None:
            self.notes.append(f"not circling over the wall ahead (seen top {max(seen):.0f} m): no circle of radius "
                              f"{radius_m:.0f} m keeps {CIRCLE_CLEAR_MARGINS * self.margin_m:.0f} m from the known "
                              f"boxes with a way in that keeps {self.margin_m:.0f} m: the field flies on")
            return False
        self.active, self.sign, self.t0, self.radius_m, self.centre = True, sign, t, radius_m, centre
        self.notes.append(f"circling {'right' if sign > 0 else 'left'} to climb over the wall ahead (seen top "
                          f"{max(seen):.0f} m): centre ({self.centre[0]:.0f}, {self.centre[1]:.0f}) m, "
                          f"radius {radius_m:.0f} m")
        return True

    def step(self, t: float, position: FloatArray, heading_rad: float, goal: FloatArray, boxes: Sequence[Box],
             vrate_limit_mps: float, field: tuple[float, float],
             seen_tops: Mapping[Box, float] | None = None) -> tuple[float, float] | None:
        """(heading, vertical rate) to command while circling (climbing at the limit
        until above the boxes in the way, level after), and then straight at the
        goal as `_cross` says; None once done (or
        after ``max_s`` of circling, or at once where a box in the way stands
        above the ceiling by its seen top, or by its height where none was
        seen)."""
        if self.crossing is None and not self.active:
            return None  # nearly every step: no work on the guidance path
        to_goal = math.atan2(float(goal[0] - position[0]), float(goal[1] - position[1]))
        if self.crossing is not None:
            return self._cross(position, to_goal, boxes, goal, vrate_limit_mps, field)
        tallest, farthest, seen = in_the_way(boxes, position, goal, self.margin_m, self.reach_m, seen_tops)
        if seen + self.margin_m > self.ceiling_m:  # something in the way is taller than worth climbing
            self.active = False
            self.notes.append(f"circle given up at {position[2]:.0f} m: a box in the way stands {seen:.0f} m high")
            return None
        facing = abs(math.remainder(heading_rad - to_goal, 2.0 * math.pi)) <= FACING_RAD
        high_enough = position[2] >= tallest + self.margin_m  # then level: the rest of the lap only faces the goal
        if (high_enough and facing) or t - self.t0 > self.max_s:
            self.active = False
            if t - self.t0 <= self.max_s:
                here = np.asarray(position[:2], dtype=float).copy()
                to_lose = max(float(position[2] - goal[2]), 0.0) / self.descent_slope if self.descent_slope > 0 else 0.0
                self.crossing = (here, farthest + self.margin_m, farthest + self.margin_m + self.reach_m + to_lose)
                self.notes.append(f"circle left at {position[2]:.0f} m after {t - self.t0:.0f} s: crossing "
                                  f"{farthest:.0f} m of boxes up to {tallest:.0f} m, straight at the goal")
                return to_goal % (2.0 * math.pi), max(field[1], 0.0)
            self.notes.append(f"circle given up after {self.max_s:.0f} s at {position[2]:.0f} m")
            return None
        heading = circle_heading(position, heading_rad, self.centre, self.radius_m, self.sign)
        return heading, 0.0 if high_enough else vrate_limit_mps

    def _cross(self, position: FloatArray, to_goal: float, boxes: Sequence[Box], goal: FloatArray,
               vrate_limit_mps: float, field: tuple[float, float]) -> tuple[float, float] | None:
        """The straight part after the circle (see `step`). Over the boxes it does
        not descend. Past them it goes on at the goal while the aircraft is too
        high to reach it at ``descent_slope`` (descending at the limit: over the
        goal it turns about it, the paper's "loiter-like manoeuvre ... to
        descend"), or while the field still points back over the wall (its lee
        panels draw it in); never while a box in the way stands within the
        margin of the aircraft, and never farther than the altitude to lose
        takes (plus ``reach_m``)."""
        assert self.crossing is not None
        start, until, longest = self.crossing
        flown = math.hypot(float(position[0] - start[0]), float(position[1] - start[1]))
        tallest, _, _ = in_the_way(boxes, position, goal, self.margin_m, self.reach_m)
        clear = tallest + self.margin_m <= position[2]
        if clear and flown < until:
            return to_goal % (2.0 * math.pi), max(field[1], 0.0)
        distance = math.hypot(float(goal[0] - position[0]), float(goal[1] - position[1]))
        too_high = self.descent_slope > 0.0 and position[2] - goal[2] > self.descent_slope * distance
        if clear and too_high and flown < longest:
            return to_goal % (2.0 * math.pi), -vrate_limit_mps
        if (clear and flown < until + self.reach_m
                and abs(math.remainder(field[0] - to_goal, 2.0 * math.pi)) > 0.5 * math.pi):
            return to_goal % (2.0 * math.pi), field[1]
        self.crossing = None
        self.notes.append(f"crossing done after {flown:.0f} m at {position[2]:.0f} m: the field flies on")
        return None
