"""Mission logic (paper Sec. 3–4): goals, when to re-solve, what to command.

- Obstacle avoidance is active whenever the local map knows an obstacle; with
  none, the field is the sink (λ_g = 1000) and the uniform flow alone.
- The uniform flow's direction is from the *leg start* to the goal (as in the
  paper). A leg starts at the mission start, when a goal is reached, and when
  avoidance switches on (the map goes from no obstacle to some). While no
  obstacle is known the leg start follows the aircraft, so the flow points at
  the goal from wherever the last avoidance manoeuvre left it
  (``flow_anchor = "current"`` re-anchors at every re-solve instead). A leg
  also starts again where the aircraft is once it is ``restart_past_goal_m``
  beyond the goal along the leg, the goal not reached, and the field there
  carries it farther from the goal: source panels can push the path out of
  the sink's capture tube, and downstream of the sink the uniform flow
  carries the aircraft away from the goal for as long as a box stays known
  (an independent waypoint mission flew 2 km past its goal). A path that
  swings round a box and comes back into the sink from beyond it is not cut.
- The field is re-solved only when the set of known boxes or the leg changes
  materially (``resolve_tolerance_m``: a box added or removed, or one that
  moved, grew or rose by more than that; a new leg start or goal). With no
  box known the leg start follows the aircraft: the empty field is then
  re-pointed, not re-solved (it has nothing else to solve).
- A goal is reached within ``goal_radius_m`` (3D), or when the aircraft
  passes it (its closest approach) within ``goal_pass_radius_m`` horizontally
  at the goal's altitude ± ``goal_radius_m`` (a fixed-wing that turns wider
  than its goal radius can orbit a point for ever: see `MissionParams`);
  then the next goal, or, after the last, the mission is complete.
- If a solve fails (goal inside a known box, infeasible or singular), the last
  good field is kept and the failure counted; with none, the empty field leads
  straight to the goal. Either way a reference is always produced.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from bridge.scan import Scan
from planner.dead_end import CIRCLE_TURN_RADII, DeadEndClimb
from planner.errors import FieldError, GoalInsideObstacleError, InfeasibleFieldError
from planner.field import FieldParams, PotentialField
from planner.guidance import approach_reference, glide_excess_m, glide_limited_vrate, reference, start_line_distance
from planner.local_map import LocalMap, MapParams
from planner.obstacles import Box
from planner.panel_cache import PanelMatrixCache
from planner.reversal import ReversalTurn, wall_ahead
from planner.safety import G, SafetyEvent, SafetyMonitor, SafetyParams, Snapshot

FloatArray = NDArray[np.float64]


CLIMB_TALL_M = 1000.0


def _taller(box: Box) -> Box:
    """``box`` as the field sees a box it must go round: `CLIMB_TALL_M` taller."""
    return Box(box.center, box.size, box.height + CLIMB_TALL_M, box.yaw_deg)


def _horizontal_distance(box: Box, x: FloatArray) -> float:
    """Distance from ``x`` to ``box``'s footprint, in the horizontal plane."""
    return float(box.distance(np.array([[x[0], x[1], min(x[2], box.height / 2)]]))[0])


def _within_horizontally(box: Box, x: FloatArray, radius: float) -> bool:
    """`_horizontal_distance` <= ``radius``, with boxes whose footprint circle
    (half the diagonal round the centre) stays more than 1 mm beyond it
    rejected in scalar arithmetic first: the footprint lies inside that
    circle, so they are farther, and most boxes are (the glide asks at every
    step above its cone)."""
    reach = radius + 0.5 * math.hypot(box.size[0], box.size[1]) + 1e-3
    if math.hypot(float(x[0]) - box.center[0], float(x[1]) - box.center[1]) > reach:
        return False
    return _horizontal_distance(box, x) <= radius


def _same_field(solved: tuple, key: tuple, tolerance_m: float) -> bool:
    """Whether the field solved for ``solved`` (boxes, leg start, goal index)
    serves ``key`` unchanged within ``tolerance_m`` (`MissionParams.resolve_tolerance_m`):
    the same leg, as many boxes, each within the tolerance. A map update that
    changes nothing, or next to nothing (a height raised by a hair), then
    costs no solve."""
    if tolerance_m <= 0.0 or solved[1:] != key[1:] or len(solved[0]) != len(key[0]):
        return False
    for (c0, s0, h0, y0), (c1, s1, h1, y1) in zip(solved[0], key[0], strict=True):
        if (abs(c0[0] - c1[0]) > tolerance_m or abs(c0[1] - c1[1]) > tolerance_m
                or abs(s0[0] - s1[0]) > tolerance_m or abs(s0[1] - s1[1]) > tolerance_m
                or abs(h0 - h1) > tolerance_m):
            return False
        turn = abs((y0 - y1 + 90.0) % 180.0 - 90.0)  # yaw is an axis: 0 and 180 are one
        if math.radians(turn) * 0.5 * max(s0[0], s1[0]) > tolerance_m:
            return False
    return True


def _redirected(field: PotentialField, start: FloatArray) -> PotentialField | None:
    """The field with no boxes for a new leg start, from the last one: with no
    panels `PotentialField.solve` computes only the flow's direction, and the
    leg start of the empty field follows the aircraft, so this is what a
    solve would return, at a small fraction of its cost. None if ``field``
    has boxes or the leg has no direction."""
    if field.boxes or len(field.strengths):
        return None
    x_s = np.array(start, dtype=float).reshape(-1)
    leg = field.goal - x_s
    length = float(np.linalg.norm(leg))
    if x_s.shape != (3,) or not (np.all(np.isfinite(x_s)) and length > 0.0):
        return None
    return dataclasses.replace(field, start=x_s, flow_direction=leg / length)


class MissionParams(Params, frozen=True):
    goal_radius_m: Annotated[float, msgspec.Meta(gt=0.0)] = 50.0
    goal_pass_radius_m: Annotated[float, msgspec.Meta(ge=0.0)] = 90.0
    """a goal passed (closest approach, then moving away) this near horizontally, within ``goal_radius_m`` of
    its altitude, is reached too: the acceptance of ArduPlane's WP_RADIUS default. A sink pulls an aircraft
    whose turn radius (85 m) exceeds the goal radius round the goal: ArduPlane SITL on paper-1 orbited it at
    53-180 m for 1,900 s and never came within 50 m. 0 (or anything up to ``goal_radius_m``): off"""
    guidance_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 10.0
    flow_anchor: Literal["leg_start", "current"] = "leg_start"
    lookahead_s: Annotated[float, msgspec.Meta(ge=0.0, le=30.0)] = 0.0
    safety: SafetyParams = msgspec.field(default_factory=SafetyParams)
    adapt_field: bool = True  # a field for exactly the known boxes (see `AvoidancePlanner._solve_adapted`)
    unseen_tops_round: bool = False  # boxes whose top the map has not seen go to the field CLIMB_TALL_M taller
    climb_aware: bool = False  # boxes the aircraft cannot climb over in the distance left go to the field taller
    climb_margin_m: Annotated[float, msgspec.Meta(ge=0.0)] = 20.0  # over a box's top, for `climb_aware`
    blend_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.0  # old → new field's reference after a re-solve
    glide_fraction: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.8
    """above the cone that reaches the goal at this fraction of the steepest descent (vrate limit / airspeed),
    descend (`planner.guidance.glide_limited_vrate`), never lower than ``climb_margin_m`` over a known box
    within ``glide_clear_radius_m``; 0 = the field's vertical rate alone"""
    glide_clear_radius_m: Annotated[float, msgspec.Meta(ge=0.0)] = 200.0
    """known boxes this near (horizontally) set the glide's floor: those lower than the aircraft, and all of
    them while the field asks for a climb"""
    glide_until_m: Annotated[float, msgspec.Meta(ge=0.0)] = 300.0
    """the glide stops this far (horizontally) from the goal: the sink's own pull brings the aircraft in
    (gliding to the end, ArduPlane SITL passed beside paper-1's goal and circled it for 2,000 s)"""
    reversal_deg: Annotated[float, msgspec.Meta(ge=0.0, lt=180.0)] = 135.0
    """a reference this far off the heading is a reversal; a leg's first is held through on one side
    (`planner.reversal`): the side the reference swung round on or, after a jump to behind the aircraft, round
    the nearer end of the wall ahead, not the autopilot's short way, which at 180° is round-off; 0 = off"""
    reversal_reach_m: Annotated[float, msgspec.Meta(gt=0.0)] = 500.0  # how far ahead a wall counts for it
    reversal_tie_m: Annotated[float, msgspec.Meta(ge=0.0)] = 30.0  # ends this near alike are a tie
    reversal_tie: Literal["left", "right"] = "left"
    """the side a tie turns to: a convention (nothing the aircraft knows tells the sides apart), so that every
    aircraft near the line turns alike; measured on paper-3 (README, "The turn through a reversal")"""
    dead_end_ceiling_m: Annotated[float, msgspec.Meta(ge=0.0)] = 450.0
    """at a leg's first reversal before a wall whose seen top (plus ``dead_end_margin_m``) is at most this,
    circle climbing until above the boxes in the way and facing the goal (`planner.dead_end`: the paper's set 2,
    turned back "always ascending"); 0 = off"""
    dead_end_margin_m: Annotated[float, msgspec.Meta(ge=0.0)] = 30.0  # over the tops in the way, to leave it
    dead_end_radius: Annotated[float, msgspec.Meta(ge=1.0, le=3.0)] = CIRCLE_TURN_RADII  # the circle, in turn radii
    dead_end_turn_factor: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.7
    """the circle's turn radius is the one at this fraction of the bank's turn rate, or at the slower one the
    safety monitor has measured: at a leg's first reversal it has rarely seen the airframe turn, and ArduPlane
    SITL (0.72) flew a circle sized for the model's own turn 3 m into paper-2's west wall"""
    dead_end_max_s: Annotated[float, msgspec.Meta(gt=0.0)] = 150.0
    """the longest the circle is flown (paper-2 circles 50-110 s; 300 s, tried first, let `panelnav eval` seeds
    circle through their time limit)"""
    restart_past_goal_m: Annotated[float, msgspec.Meta(ge=0.0)] | None = 100.0
    """a new leg starts where the aircraft is once it is this far beyond the goal along the leg, the goal not
    reached, and the field there carries it farther from the goal (the flow then points back at the goal from
    there); None: the leg keeps its start"""
    resolve_tolerance_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    """the field is re-solved only for a material change: a box added or removed, or one whose centre, size or
    height changed by more than this (or whose yaw moved its ends by more), or a new leg; 0 = any change
    re-solves (the default: a flight near its limits is chaotic, and 0.05 m turned `panelnav eval` seed 29's
    timeout into a collision while halving its solves; 0.001 m changed no flight measured)"""


@dataclass(frozen=True)
class Guidance:
    """One reference for the autopilot, with what produced it."""

    t: float
    heading_rad: float
    vrate_mps: float
    airspeed_mps: float
    u: FloatArray
    goal_index: int
    known_boxes: int
    complete: bool
    manoeuvre: str = ""  # the safety monitor's escape being flown; "" = the field's reference
    event: SafetyEvent | None = None  # what the monitor did at this step, if anything


class AvoidancePlanner:
    """Local map + potential field + guidance, fed by scans and the UAV position."""

    def __init__(
        self,
        goals: Sequence[Sequence[float]],
        field_params: FieldParams | None = None,
        map_params: MapParams | None = None,
        mission: MissionParams | None = None,
        airspeed_mps: float = 22.0,
        vrate_limit_mps: float = 3.3,
        start: tuple[Sequence[float], float] | None = None,
    ) -> None:
        """``start``: the scenario's start (ENU position, heading in rad). An aircraft
        that is still before its start line (an autopilot's take-off ends behind
        it) is first flown onto the start's track at the start's altitude
        (`planner.guidance.approach_reference`, with the safety monitor on);
        the map fills meanwhile, and the field and its first leg begin at the
        line. None: the field from the first guidance (an aircraft that starts
        on the line, as the simulator's does, never notices the difference)."""
        if not goals:
            raise ValueError("a mission needs at least one goal")
        self.goals = [np.asarray(g, dtype=float) for g in goals]
        self.field_params = field_params or FieldParams()
        self.map = LocalMap(map_params)
        self.mission = mission or MissionParams()
        self.airspeed_mps = airspeed_mps
        self.vrate_limit_mps = vrate_limit_mps
        self.goal_index = 0
        self._pass_closest_m: float | None = None  # closest approach inside the goal's pass disc (`_at_goal`)
        self.complete = False
        self.field: PotentialField | None = None
        self._panel_cache = PanelMatrixCache()  # P and its LU of the last box set (planner.panel_cache)
        self.solves = 0
        self.solve_failures = 0
        self._leg_start: FloatArray | None = None
        self._solved_key: tuple | None = None
        self._boxes: list[Box] = []
        self._seen_tops: dict[Box, float] = {}  # the map's seen tops of ``_boxes`` (`LocalMap.seen_tops`)
        self._field_boxes: list[Box] = []  # what the field is solved for (climb-limited boxes taller)
        self._monitor_boxes: list[Box] = []  # what the safety monitor checks against (`_continued`)
        self._blend_old: PotentialField | None = None
        self._blend_new: PotentialField | None = None
        self._blend_t = 0.0
        self.safety = SafetyMonitor(self.mission.safety, seen=self.map.swept_at)
        self.reversal = ReversalTurn(math.radians(self.mission.reversal_deg), self.mission.reversal_tie_m,
                                     -1 if self.mission.reversal_tie == "left" else 1, self.field_params.wingspan,
                                     self.mission.reversal_reach_m)
        self.dead_end = DeadEndClimb(self.mission.dead_end_ceiling_m,
                                     self.mission.dead_end_margin_m + self.field_params.wingspan,
                                     self.mission.dead_end_max_s, self.mission.reversal_reach_m,
                                     self.vrate_limit_mps / max(self.airspeed_mps, 1.0))
        self._approach = None if start is None else (np.asarray(start[0], dtype=float), float(start[1]))
        self.field_valid = True
        self.field_adaptations = 0
        self.events: collections.deque[SafetyEvent] = collections.deque()  # appended by refresh, popped by guidance
        self.refresh_lock = threading.RLock()
        """Held by `refresh` and `on_scan`, which own the map: a service may run them on
        a thread of their own while another answers `guidance(refresh=False)`, which
        reads the field last committed and takes the lock only to advance a goal."""

    def set_goals(self, goals: Sequence[Sequence[float]]) -> None:
        """Replace the remaining goals (a new leg starts at the next guidance)."""
        if not goals:
            raise ValueError("a mission needs at least one goal")
        self.goals = [np.asarray(g, dtype=float) for g in goals]
        self.goal_index = 0
        self.complete = False
        self._leg_start = None
        self._pass_closest_m = None
        self.reversal.rearm()
        self.dead_end.rearm()

    @property
    def goal(self) -> FloatArray:
        return self.goals[min(self.goal_index, len(self.goals) - 1)]

    @property
    def known_boxes(self) -> list[Box]:
        return list(self._boxes)

    def on_scan(self, scan: Scan) -> None:
        with self.refresh_lock:
            self.map.recentre(scan.origin)
            self.map.update(scan)

    def guidance(self, t: float, position: Sequence[float] | FloatArray,
                 velocity: Sequence[float] | FloatArray | None = None, refresh: bool = True,
                 aircraft: Snapshot | None = None) -> Guidance:
        """The reference at ``position`` (ENU), re-solving the field if needed.

        ``refresh=False`` reads the field as last solved (the goal still
        advances, and re-solves, on arrival): a service that calls `refresh`
        after each scan keeps the solve off the answer's latency.

        With ``lookahead_s > 0`` and a ``velocity``, the flow is read at the
        point the aircraft will reach in that time, which offsets the
        autopilot's lag; a point inside a known (expanded) box falls back to
        the current position."""
        x = np.asarray(position, dtype=float)
        if self.approaching(x):
            return self._approach_guidance(t, x, aircraft, refresh)
        boxes = self.refresh(x) if refresh or self.field is None or self._reaches_goal(x) else self._boxes
        assert self.field is not None
        probe = x
        if self.mission.lookahead_s > 0.0 and velocity is not None:
            ahead = x + self.mission.lookahead_s * np.asarray(velocity, dtype=float)
            margin = self.field_params.wingspan
            if not any(b.contains(ahead[None], margin=margin)[0] for b in boxes):
                probe = ahead
        u = self.field.velocity(probe)[0]
        u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
        if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)) or u0 == u1 == u2 == 0.0:
            u = self.goal - x  # at the sink itself or a stagnation point: head for the goal
        u = self._blended(t, probe, u)
        heading, vrate = reference(u, self.airspeed_mps, self.vrate_limit_mps)
        vrate = self._glide(x, vrate, boxes)
        if aircraft is not None:
            first_reversal = not self.reversal.used
            heading = self.reversal.heading(heading, aircraft.heading_rad, boxes, x)
            if first_reversal and self.reversal.used:
                self._consider_dead_end(t, boxes, x, aircraft)
            circling = self.dead_end.step(t, x, aircraft.heading_rad, self.goal, boxes, self.vrate_limit_mps,
                                          (heading, vrate), self._seen_tops)
            if circling is not None:
                heading, vrate = circling
            while self.dead_end.notes:
                self.events.append(SafetyEvent("dead_end", "", self.dead_end.notes.popleft(), "info"))
        return self._monitored(t, heading, vrate, u, boxes, aircraft, self.field_valid or not boxes)

    def _consider_dead_end(self, t: float, boxes: list[Box], x: FloatArray, aircraft: Snapshot) -> None:
        """The leg's first reversal latched just now: climb out of the pocket if the
        wall ahead can be climbed (`planner.dead_end`)."""
        wall, _, _ = wall_ahead(boxes, x, aircraft.heading_rad, self.field_params.wingspan,
                                self.mission.reversal_reach_m)
        model = self.safety.model
        factor = min(self.safety.predictor.turn_factor, self.mission.dead_end_turn_factor)
        turn = G * factor * math.tan(math.radians(model.max_bank_deg))
        turn_radius = max(aircraft.airspeed_mps, self.airspeed_mps) ** 2 / turn
        self.dead_end.consider(t, [boxes[k] for k in wall], boxes, self._seen_tops, x, aircraft.heading_rad,
                               self.reversal.sign, self.mission.dead_end_radius * turn_radius, self.map.swept_at,
                               turn_radius)

    def _monitored(self, t: float, heading: float, vrate: float, u: FloatArray, boxes: list[Box],
                   aircraft: Snapshot | None, nominal_valid: bool) -> Guidance:
        """The nominal reference through the safety monitor (when the aircraft's state is known)."""
        if aircraft is None or self.complete:
            return Guidance(t, heading, vrate, self.airspeed_mps, u, self.goal_index, len(boxes), self.complete)
        d = self.safety.step(t, aircraft, (heading, vrate, self.airspeed_mps), self._monitor_boxes,
                             nominal_valid=nominal_valid)
        return Guidance(t, d.heading_rad, d.vrate_mps, d.airspeed_mps, u, self.goal_index, len(boxes), self.complete,
                        d.manoeuvre, d.event)

    def _glide(self, x: FloatArray, vrate: float, boxes: Sequence[Box]) -> float:
        """``mission.glide_fraction``: descend onto the cone that reaches the goal,
        not below the known boxes near the aircraft that it may be flying over
        (see `glide_limited_vrate`). A box taller than the aircraft is a wall
        beside it, for the field and the monitor, not a floor (counted, one 200 m
        aside kept aircraft 200 m above the goal from descending at all) --
        except while the field asks for a climb: then it may be the wall the
        field is climbing over (paper set 2's cross wall, never climbed over
        when the glide pulled down in the U before it)."""
        fraction, until = self.mission.glide_fraction, self.mission.glide_until_m
        gradient = fraction * self.vrate_limit_mps / max(self.airspeed_mps, 1.0)
        if fraction <= 0.0 or glide_excess_m(x, self.goal, gradient, until) <= 0.0:
            return vrate  # below the cone (most steps): no box distances on the guidance path
        radius = self.mission.glide_clear_radius_m
        tops = [b.height for b in boxes if (vrate > 0.0 or b.height < x[2]) and _within_horizontally(b, x, radius)]
        floor = max(tops) + self.field_params.wingspan + self.mission.climb_margin_m if tops else -math.inf
        return glide_limited_vrate(x, self.goal, vrate, gradient, floor, self.vrate_limit_mps, until)

    def approaching(self, position: Sequence[float] | FloatArray) -> bool:
        """Whether ``position`` is still before the start line (see ``start``); once
        past it, never again. Lock-free (guidance must not wait for a refresh in
        progress): the latch only ever goes to None, from either thread."""
        approach = self._approach
        if approach is None:
            return False
        along, _ = start_line_distance(position, approach[0], approach[1])
        if along >= 0.0:
            self._approach = None
            return False
        return True

    def _approach_guidance(self, t: float, x: FloatArray, aircraft: Snapshot | None, refresh: bool) -> Guidance:
        approach = self._approach
        if approach is None:  # the other thread crossed the line just now
            return self.guidance(t, x, aircraft=aircraft)
        start, heading0 = approach
        boxes = self.refresh(x) if refresh else list(self._boxes)  # refresh: the map only, before the line
        heading, vrate = approach_reference(x, start, heading0, self.vrate_limit_mps)
        u = np.array([math.sin(heading), math.cos(heading), vrate / self.airspeed_mps])
        return self._monitored(t, heading, vrate, u, boxes, aircraft, True)

    def _blended(self, t: float, probe: FloatArray, u: FloatArray) -> FloatArray:
        """``mission.blend_s`` > 0: for that long after a re-solve the reference
        turns from the old field's direction to the new one's linearly (both
        unit vectors), so a change of the map does not swing it in one step."""
        blend = self.mission.blend_s
        if blend <= 0.0:
            return u
        if self.field is not self._blend_new:
            self._blend_old, self._blend_new, self._blend_t = self._blend_new, self.field, t
        w = (t - self._blend_t) / blend
        if self._blend_old is None or w >= 1.0:
            return u
        old = self._blend_old.velocity(probe)[0]
        if not np.all(np.isfinite(old)) or not np.any(old):
            return u
        mixed = (1.0 - w) * old / np.linalg.norm(old) + w * u / np.linalg.norm(u)
        return mixed if np.any(mixed) else u

    def _at_goal(self, x: FloatArray) -> bool:
        """Within the goal radius, or passing the goal within its pass radius
        (``MissionParams.goal_pass_radius_m``): the closest horizontal approach
        inside that disc at the goal's altitude is remembered, and the goal is
        passed once the aircraft is 1 m farther than that or has left the disc."""
        d = x - self.goal
        radius = self.mission.goal_radius_m
        if math.sqrt(float(d.dot(d))) <= radius:  # np.linalg.norm's own arithmetic, without its call overhead
            return True
        if self.mission.goal_pass_radius_m <= radius:
            return False
        horizontal = math.hypot(d[0], d[1])
        if horizontal <= self.mission.goal_pass_radius_m and abs(d[2]) <= radius:
            if self._pass_closest_m is None or horizontal < self._pass_closest_m:
                self._pass_closest_m = horizontal
                return False
            return horizontal > self._pass_closest_m + 1.0
        return self._pass_closest_m is not None  # it was in the disc and has left it

    def _reaches_goal(self, x: FloatArray) -> bool:
        """Advance the goal if ``x`` is at it (`_at_goal`; under `refresh_lock`, so a
        refresh running on another thread cannot advance the same goal twice)."""
        if self.complete or not self._at_goal(x):
            return False
        with self.refresh_lock:
            return self._advance_goal(x)

    def refresh(self, position: Sequence[float] | FloatArray) -> list[Box]:
        """Bring goal, map boxes, leg and field up to date for ``position``; returns the
        known boxes. `guidance` calls it; a service may call it after new scans so
        the next guidance only has to evaluate the flow."""
        with self.refresh_lock:
            return self._refresh(np.asarray(position, dtype=float))

    def _refresh(self, x: FloatArray) -> list[Box]:
        if self.approaching(x):  # no field, no leg before the start line: the map only
            self.map.recentre(x)
            self._boxes = self.map.boxes()
            self._monitor_boxes = self._continued(self._boxes)
            return list(self._boxes)
        self._advance_goal(x)
        self.map.recentre(x)
        boxes = self.map.boxes()
        self._seen_tops = self.map.seen_tops()  # read here, under the lock: guidance takes it without
        avoidance_switches_on = bool(boxes) and not self._boxes
        if (self._leg_start is None or self.mission.flow_anchor == "current" or not boxes
                or avoidance_switches_on):
            self._leg_start = x.copy()
        elif (why := self._past_goal(x)) is not None:
            self.events.append(SafetyEvent("leg_restarted", "", why, "info"))
            self._leg_start = x.copy()
            self.reversal.rearm()  # the turn back is the new leg's first reversal, held through on one side
        self._boxes = boxes
        self._monitor_boxes = self._continued(boxes)
        self._field_boxes = self.climb_limited(boxes, x) if self.mission.climb_aware else boxes
        if self.mission.unseen_tops_round:
            unseen = self.map.unseen_tops()
            self._field_boxes = [_taller(b) if o in unseen else b
                                 for b, o in zip(self._field_boxes, boxes, strict=True)]
        self._ensure_field(x)
        return boxes

    def _continued(self, boxes: list[Box]) -> list[Box]:
        """The boxes the monitor checks: the map's, each carried on over the cells
        the range finder has not swept (``mission.safety.unswept_continuation_m``)."""
        return self.map.continued_into_unswept(boxes, self.safety.params.unswept_continuation_m)

    def climb_limited(self, boxes: Sequence[Box], x: FloatArray) -> list[Box]:
        """``mission.climb_aware``: a box whose top (plus wingspan and
        ``climb_margin_m``) the aircraft cannot reach at the vertical-rate limit
        in the horizontal distance to it (climb gradient ḣ_max / V) goes to the
        field ``CLIMB_TALL_M`` taller, so the flow goes round it instead of asking
        for a climb the aircraft cannot fly. The safety monitor still sees it
        as it is."""
        gradient = self.vrate_limit_mps / max(self.airspeed_mps, 1.0)
        out = []
        for b in boxes:
            d = _horizontal_distance(b, x)
            need = b.height + self.field_params.wingspan + self.mission.climb_margin_m - x[2]
            if need > gradient * d:
                b = _taller(b)
            out.append(b)
        return out

    def _past_goal(self, x: FloatArray) -> str | None:
        """Why the leg restarts at ``x`` (the event's words), or None: ``restart_past_goal_m`` beyond the goal
        along the leg (`planner.guidance.start_line_distance` from the goal on the leg's heading), the goal not
        reached, and the field at ``x`` carrying the aircraft farther from the goal (the flow downstream of the
        sink)."""
        limit = self.mission.restart_past_goal_m
        if limit is None or self.complete or self.field is None or self._leg_start is None:
            return None
        de, dn = self.goal[0] - self._leg_start[0], self.goal[1] - self._leg_start[1]
        if math.hypot(de, dn) < 1e-6:  # the leg has no direction
            return None
        beyond, aside = start_line_distance(x, self.goal, math.atan2(de, dn))
        if beyond <= limit:
            return None
        away = float(self.field.velocity(x[None])[0].dot(x - self.goal))
        if not (math.isfinite(away) and away > 0.0):
            return None
        return (f"{beyond:.0f} m beyond goal {self.goal_index} along its leg, {abs(aside):.0f} m aside: "
                "a new leg from here")

    def _advance_goal(self, x: FloatArray) -> bool:
        """Next goal (a new leg from here) once at the goal (`_at_goal`); True if it advanced."""
        if self.complete or not self._at_goal(x):
            return False
        self._pass_closest_m = None
        self.goal_index += 1
        self._leg_start = x.copy()
        self.reversal.rearm()
        self.dead_end.rearm()
        if self.goal_index >= len(self.goals):
            self.complete = True
            self.goal_index = len(self.goals) - 1
        return True

    def _ensure_field(self, x: FloatArray) -> None:
        start = self._leg_start if self._leg_start is not None else x
        leg = self.goal - start
        if math.sqrt(float(leg.dot(leg))) < 1e-6:  # the leg has no direction: any will do
            start = self.goal + np.array([0.0, 1.0, 0.0])
        layered = self.mission.climb_aware or self.mission.unseen_tops_round  # the field's boxes differ from the map's
        boxes = self._field_boxes if layered else self._boxes
        key = (tuple((b.center, b.size, b.height, b.yaw_deg) for b in boxes), tuple(start), self.goal_index)
        if self.field is not None and self._solved_key is not None and (
                key == self._solved_key or _same_field(self._solved_key, key, self.mission.resolve_tolerance_m)):
            return
        self._solved_key = key
        same_goal = self.field is not None and np.array_equal(self.field.goal, self.goal)
        redirected = _redirected(self.field, start) if not boxes and same_goal and self.field is not None else None
        if redirected is not None and redirected.params == self.field_params:  # no boxes: only the direction
            self.field, self.field_valid = redirected, True
            return
        if not self.mission.adapt_field:  # today's rule: keep the last good field
            try:
                self.field = PotentialField.solve(boxes, start, self.goal, self.field_params, cache=self._panel_cache)
                self.solves += 1
                self.field_valid = True
            except FieldError:
                self.solve_failures += 1
                if self.field is None or not np.array_equal(self.field.goal, self.goal):
                    self.field = PotentialField.solve([], start, self.goal, self.field_params, cache=self._panel_cache)
            return
        field, note = self._solve_adapted(list(boxes), start, x)
        if field is not None:
            self.field, self.field_valid = field, True
            self.solves += 1
            if note:
                self.field_adaptations += 1
                self.events.append(SafetyEvent("field_adapted", "", note, "warning"))
            return
        self.solve_failures += 1
        self.field_valid = False  # no field for these boxes: the safety monitor flies an escape
        self.events.append(SafetyEvent("field_invalid", "", note, "alarm"))
        if self.field is None or not np.array_equal(self.field.goal, self.goal):
            self.field = PotentialField.solve([], start, self.goal, self.field_params, cache=self._panel_cache)

    def _solve_adapted(self, boxes: list[Box], start: FloatArray, x: FloatArray) -> tuple[PotentialField | None, str]:
        """A field for the known ``boxes``, adapting the parameters when the paper's
        have none (``mission.adapt_field``). The rule, in order:

        - the goal inside a known (expanded) box: that box is left out of the
          field (the safety monitor still keeps clear of it);
        - no outflow a > 0 (InfeasibleFieldError): a_max is linear in λ_g
          (DESIGN.md: a_max = (AᵀP⁻¹W − λ_g)/(AᵀP⁻¹A), W linear in λ_g), so a
          second solve at 2 α gives the line, and α is set to twice the root
          (if a_max grows with α) or half of it (if it falls);
        - no α > 0 at all (a_max < 0 even as λ_g → 0), or a singular P: the
          box farthest from the aircraft is left out and the rule starts again.

        Every adaptation is returned as a note (an event); the safety monitor
        checks against every known box whatever the field was solved for.
        None: no field even with one box (the monitor then flies an escape)."""
        params = self.field_params
        notes: list[str] = []
        dropped = 0
        while True:
            result, note = self._solve_alpha(boxes, start, params)
            if result is not None:
                if dropped:
                    notes.append(f"{dropped} farthest box(es) left out of the field")
                return result, "; ".join(n for n in (*notes, note) if n)
            if note.startswith("goal inside"):
                index = int(note.split()[-1])
                box = boxes.pop(index)
                notes.append(f"goal inside the known box at ({box.center[0]:.0f}, {box.center[1]:.0f}): "
                             "left out of the field")
                continue
            if len(boxes) <= 1:
                return None, "; ".join((*notes, note))
            far = int(np.argmax([np.hypot(*(np.asarray(b.center) - x[:2])) for b in boxes]))
            boxes.pop(far)
            dropped += 1

    def _solve_alpha(self, boxes: list[Box], start: FloatArray, params: FieldParams) -> tuple[PotentialField | None,
                                                                                               str]:
        """Solve at the paper's α, else at the α the linear rule gives (see `_solve_adapted`)."""
        try:
            return PotentialField.solve(boxes, start, self.goal, params, cache=self._panel_cache), ""
        except GoalInsideObstacleError as exc:
            return None, f"goal inside {exc.box_index}"
        except InfeasibleFieldError as first:
            alpha2 = 2.0 * params.alpha
            try:
                field = PotentialField.solve(boxes, start, self.goal, msgspec.structs.replace(params, alpha=alpha2),
                                             cache=self._panel_cache)
                return field, f"no outflow at alpha {params.alpha:g} (a_max {first.a_max:.3g}): alpha {alpha2:g}"
            except InfeasibleFieldError as second:
                slope = (second.a_max - first.a_max) / (alpha2 - params.alpha)
                root = params.alpha - first.a_max / slope if slope != 0.0 else math.nan
                alpha = 2.0 * root if slope > 0.0 else 0.5 * root
                if not (math.isfinite(alpha) and alpha > 0.0):
                    return None, f"no outflow for any alpha (a_max {first.a_max:.3g} at alpha {params.alpha:g})"
                try:
                    field = PotentialField.solve(boxes, start, self.goal, msgspec.structs.replace(params, alpha=alpha),
                                                 cache=self._panel_cache)
                except FieldError as exc:
                    return None, f"no field after adapting alpha to {alpha:.3g}: {exc}"
                return field, f"no outflow at alpha {params.alpha:g} (a_max {first.a_max:.3g}): alpha {alpha:.3g}"
            except FieldError as exc:
                return None, f"no field at alpha {alpha2:g}: {exc}"
        except FieldError as exc:
            return None, f"no field for the known boxes: {exc}"

    def pop_events(self) -> list[SafetyEvent]:
        """Field and climb-out events since the last call (adapted parameters, no valid
        field, what `planner.dead_end`'s climb did)."""
        events = []
        while self.events:  # deque: appends on another thread are never lost
            events.append(self.events.popleft())
        return events
