"""Safety monitor: the paper's mission control with a predefined emergency
manoeuvre (Sec. 5), built as a gatekeeper over the potential field.

The paper cannot prove the flow never leads into an obstacle, and it ignores
the aircraft's dynamics. This module closes that gap with a backup-manoeuvre
check (Schouwenaars, How and Feron: a loiter circle is a safe terminal set for
a fixed-wing aircraft; Gurriet et al.: backup control barrier functions):

1. A prediction model of the aircraft and its autopilot (`FixedWingModel`,
   the same laws as `sim_vehicle.aircraft`): bank tracks its command with a
   first-order lag (τ_φ) and a roll-rate limit, the heading hold commands
   φ = atan(k_ψ Δψ V / g) within ±φ_max, the turn rate is g tan φ / V at the
   airspeed, which follows its command with the autopilot's lag τ_V, the
   vertical rate follows its command with a lag τ_h and saturates at ±ḣ_max
   (3.3 m/s), and the estimated wind drifts everything.
2. The escape manoeuvres (`ESCAPES`): ``hard_left`` and ``hard_right`` (level,
   maximum bank), ``climb_left`` and ``climb_right`` (maximum bank, maximum
   climb), ``climb`` (maximum climb on the current heading for
   ``climb_straight_s``, then a climbing hard turn to the clearer side), and
   the ``climb_out`` escapes (the same on a heading turned ``climb_out_deg``
   to either side: at the entrance of a gap narrower than a loiter circle
   every circle flown from there meets a wall, and only an escape that
   reaches past the gap keeps clear). All
   fly at the slowest safe airspeed (`escape_airspeed_mps`: 1.2 × the stall
   speed at maximum bank), as a pilot slows for a canyon turn: the circle's
   radius goes with V² (50 m at 16.8 m/s against 85 m at 22 m/s) and the
   climb gradient with 1/V. Each is predicted through the roll-in and the
   slow-down, then one full circle at maximum bank: a hard-turn circle is a
   loiter circle, and a clear one is the terminal set (the boxes stand on
   the ground, so climbing never makes a circle less clear). Escaping at
   cruise speed left 5 collisions in `panelnav eval` seeds 0-999; re-flown
   with the slow escapes, none of the 5 collides.
3. At every guidance step the nominal reference is accepted only if, after
   following it for ``nominal_horizon_s``, at least one escape keeps at least
   ``margin_m`` from every known box expanded by the wingspan, all the way
   round its loiter circle (`SafetyMonitor.step`); a ``climb_out`` counts
   only over cells the range finder has swept (``seen``), for it reaches
   into ground the map may not know. Otherwise the escape (of all, climb-outs
   too) that keeps the most clearance from where the aircraft is now is
   flown, and an ``emergency`` event says why; when every escape runs into a known box, the
   one that runs into it latest (more time for the map to show a way out;
   taking the first of several clearances of 0 instead left 16 collisions in
   `panelnav eval` seeds 0-599, this rule 3). The monitor goes back to the field once
   the nominal check passes with ``release_margin_m`` more margin for
   ``release_s`` (hysteresis: it does not chatter), and it keeps the escape it
   chose unless that one loses its clearance and another is clearer by
   ``switch_margin_m`` (no left-right dithering).

What it cannot do: it only knows the boxes in the map (a box first seen
inside the turn radius is not escaped, and a box the map holds too small is
escaped too closely); the wind estimate is the mean drift, and a circle in
wind is predicted as the drifting trochoid it is. Clearance is checked at
samples ``sample_s`` apart, so ``margin_m`` must exceed half the distance
flown in that time (5.5 m at 22 m/s and 0.5 s).

Pure: numpy, numba kernels (`planner._predict_numba`) and dataclasses; no bus, no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from planner._predict_numba import CODES, box_clearance, clearance_minima, conservative_boxes, predict_kernel
from planner.obstacles import Box

FloatArray = NDArray[np.float64]
G = 9.80665
TWO_PI = 2.0 * math.pi

ESCAPES = ("hard_left", "hard_right", "climb", "climb_left", "climb_right")
"""the fixed escapes; the ``climb_out`` ones are named by `climb_out_name` from ``climb_out_deg``"""
ENTRY_SCORE_S = 1000.0  # an escape entering a known box after t s scores t - this (see `escape_clearances`)
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


class FixedWingModel(Params, frozen=True):
    """What the monitor predicts with: the aircraft file's inner-loop limits
    (`configs/aircraft/*.yaml`; `panelnav.scenario` fills it from there)."""

    wingspan_m: Positive = 2.415
    max_bank_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=80.0)] = 30.0
    max_roll_rate_dps: Positive = 45.0
    bank_time_constant_s: Positive = 0.5
    heading_gain_per_s: Positive = 0.5
    vrate_limit_mps: Positive = 3.3
    vrate_time_constant_s: Positive = 1.5
    stall_speed_mps: Positive = 13.0
    min_airspeed_mps: Positive = 16.0
    """the lowest airspeed the autopilot holds (stall + its margin)"""
    airspeed_time_constant_s: Positive = 3.0
    turn_efficiency: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0
    """the heading rate over g tan φ / V the aircraft file declares: the turn
    factor predicted with until one is measured in flight (``learn_turn_rate``)"""

    def slowest_safe_airspeed_mps(self) -> float:
        """The escapes' airspeed by default: 1.2 × the stall speed in a turn at
        maximum bank (the load factor raises it by 1/√cos φ), and never below
        what the autopilot holds. Slower means a tighter circle (r = V²/(g tan φ):
        49 m at 16.8 m/s against 85 m at 22) and a steeper climb for the same
        vertical rate."""
        banked_stall = self.stall_speed_mps / math.sqrt(math.cos(math.radians(self.max_bank_deg)))
        return max(self.min_airspeed_mps, 1.2 * banked_stall)


SPEED_TOLERANCE_MPS = 0.1  # a predicted airspeed this close to its target is settled
TURN_TRUST = 0.95  # a seen turn-rate ratio at least this is the model's own (1): no change
TURN_SMOOTHING_S = 10.0  # the seen ratio's time constant, seconds of banked flight
TURN_MIN_BANK_RAD = math.radians(15.0)  # below this bank the ratio is not measured (noise, wind on heading)
TURN_FACTOR_MIN = 0.5  # never predict turns slower than half the model's (a bad estimate must not freeze it)


def climb_out_name(offset_deg: float) -> str:
    """``climb_out_left_45`` for -45°, ``climb_out_right_90`` for +90° (positive is right, clockwise)."""
    return f"climb_out_{'left' if offset_deg < 0 else 'right'}_{abs(offset_deg):g}"


def escape_airspeed_mps(params: SafetyParams, model: FixedWingModel) -> float:
    """The airspeed the escapes fly: ``params.escape_airspeed_mps`` or the
    slowest safe one, never below what the autopilot holds."""
    return max(model.min_airspeed_mps, params.escape_airspeed_mps or model.slowest_safe_airspeed_mps())


class SafetyParams(Params, frozen=True):
    """The monitor's settings (scenario key ``mission.safety``)."""

    enabled: bool = True
    margin_m: Annotated[float, msgspec.Meta(ge=5.5)] = 12.0
    """clearance every accepted escape keeps beyond the known boxes expanded by the wingspan"""
    release_margin_m: NonNegative = 8.0
    """extra margin the nominal reference needs before the field flies again"""
    release_s: NonNegative = 1.0
    """how long the nominal check must pass (with the extra margin) before the field flies again"""
    switch_margin_m: NonNegative = 5.0
    """an escape in progress is changed only for one clearer by this much"""
    nominal_horizon_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.0
    """how long the nominal reference is followed before the escape is predicted"""
    climb_straight_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 8.0
    """the ``climb`` escape's straight part, before its climbing loiter circle"""
    climb_out_deg: tuple[Annotated[float, msgspec.Meta(gt=0.0, lt=180.0)], ...] = (45.0, 90.0)
    """the ``climb_out`` escapes, each way: turn this many degrees off the current heading, then as
    ``climb`` (straight and climbing for ``climb_straight_s``, then a climbing loiter circle). They
    reach past a gap narrower than a loiter circle, where every circle flown from here meets a wall
    (empty: none)"""
    sample_s: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.5
    """spacing of the clearance samples along each predicted trajectory"""
    shadow_depth_m: NonNegative = 100.0
    """a known box thinner than this (a face seen, its depth hidden behind it) is taken this deep, away
    from the aircraft: the range finder cannot see behind a face (0 = the map's boxes as they are)"""
    bridge_m: NonNegative = 20.0
    """each known box is taken this much longer at both ends of its length: the map holds a face seen
    at a distance as pieces with gaps between them, and an escape must not plan through those gaps"""
    unswept_continuation_m: NonNegative = 300.0
    """each known box is taken up to this much longer at each end of its length, over cells the range
    finder's fan has not swept (`planner.local_map.LocalMap.continued_into_unswept`): a face flown beside
    stays outside the ±30° fan, and the map holds only the piece seen at a grazing angle (0 = off)"""
    escape_airspeed_mps: Positive | None = None
    """the airspeed every escape flies; None: the slowest safe one
    (`FixedWingModel.slowest_safe_airspeed_mps`, 16.8 m/s for the Antex); never
    below the aircraft's lowest held airspeed"""
    learn_turn_rate: bool = True
    """predict turns at the rate the aircraft is seen to fly them: in banked flight the monitor compares the
    heading rate with g tan φ / V and, when the aircraft turns clearly slower than that (below
    ``TURN_TRUST`` of it, smoothed over ``TURN_SMOOTHING_S``), predicts with the ratio it sees (ArduPlane SITL
    turned at 0.72 of it, the simulator at 1.00)"""
    model: FixedWingModel | None = None
    """the aircraft; None: filled from the scenario's aircraft file"""


@dataclass(frozen=True)
class Snapshot:
    """The aircraft as the monitor needs it (ENU, SI): position, heading
    (clockwise from North), bank (positive right), true airspeed, vertical
    rate and ground velocity (for the wind estimate)."""

    position_m: FloatArray
    heading_rad: float
    bank_rad: float
    airspeed_mps: float
    vrate_mps: float
    ground_velocity_mps: FloatArray | None = None

    def air_velocity(self) -> FloatArray:
        h = math.sqrt(max(self.airspeed_mps ** 2 - self.vrate_mps ** 2, 0.0))
        return np.array([h * math.sin(self.heading_rad), h * math.cos(self.heading_rad), self.vrate_mps])


@dataclass(frozen=True)
class SafetyEvent:
    """What the monitor did, for the bus (`bridge.messages.Event`) and the log."""

    kind: str  # "emergency" (an escape starts or changes) or "emergency_cleared"
    manoeuvre: str
    reason: str
    level: str  # "alarm" for an emergency, "info" when it clears

    @property
    def detail(self) -> str:
        return f"{self.manoeuvre}: {self.reason}" if self.manoeuvre else self.reason


@dataclass(frozen=True)
class Decision:
    """The reference to fly now: the nominal one or an escape's."""

    heading_rad: float
    vrate_mps: float
    airspeed_mps: float
    manoeuvre: str  # "" while the nominal reference flies
    event: SafetyEvent | None = None
    escape_clearance_m: float = math.inf  # best escape's clearance at this check (beyond the expanded boxes)


# -- geometry --------------------------------------------------------------------------------------


class BoxArrays:
    """Known boxes as arrays for vectorised point-to-box distances."""

    def __init__(self, boxes: Sequence[Box], expand_m: float = 0.0) -> None:
        self.n = len(boxes)
        self.centre = np.array([[b.center[0], b.center[1]] for b in boxes], dtype=float).reshape(-1, 2)
        yaw = np.radians([b.yaw_deg for b in boxes])
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)
        self.half = (np.array([[b.size[0] / 2, b.size[1] / 2] for b in boxes], dtype=float).reshape(-1, 2)
                     + expand_m)
        self.top = np.array([b.height for b in boxes], dtype=float) + expand_m

    def conservative(self, viewer: FloatArray, depth_m: float, bridge_m: float, expand_m: float) -> BoxArrays:
        """These (unexpanded) boxes as the monitor takes them, vectorised: each
        footprint side shorter than ``depth_m`` extended to it away from
        ``viewer`` (as `shadowed`), each length ``bridge_m`` longer at both
        ends, then everything expanded by ``expand_m``."""
        out = object.__new__(BoxArrays)
        out.n, out.cos, out.sin = self.n, self.cos, self.sin
        # compiled, every guidance step (`planner._predict_numba.conservative_boxes`; `conservative_numpy` is the
        # same arithmetic vectorised, the reference)
        out.centre, out.half, out.top = conservative_boxes(float(viewer[0]), float(viewer[1]), self.centre, self.cos,
                                                           self.sin, self.half, self.top, float(depth_m),
                                                           float(bridge_m), float(expand_m))
        return out

    def conservative_numpy(self, viewer: FloatArray, depth_m: float, bridge_m: float, expand_m: float) -> BoxArrays:
        """`conservative` in numpy (the reference for the compiled one)."""
        out = object.__new__(BoxArrays)
        out.n, out.cos, out.sin = self.n, self.cos, self.sin
        half = self.half.copy()
        centre = self.centre.copy()
        if depth_m > 0.0 and self.n:
            de, dn = viewer[0] - centre[:, 0], viewer[1] - centre[:, 1]
            along = self.cos * de + self.sin * dn
            across = -self.sin * de + self.cos * dn
            short = half < depth_m / 2
            grow = np.where(short, depth_m / 2 - half, 0.0)
            shift_l = -np.copysign(grow[:, 0], along)
            shift_w = -np.copysign(grow[:, 1], across)
            centre[:, 0] += self.cos * shift_l - self.sin * shift_w
            centre[:, 1] += self.sin * shift_l + self.cos * shift_w
            half = np.where(short, depth_m / 2, half)
        half[:, 0] += bridge_m
        out.centre, out.half, out.top = centre, half + expand_m, self.top + expand_m
        return out

    def clearance(self, points: FloatArray) -> FloatArray:
        """Distance of each point (N,3) to the nearest box (0 inside), (N,).
        Compiled (`planner._predict_numba.box_clearance`): it runs on every
        predicted sample at every guidance step; `clearance_numpy` is the
        same formula vectorised."""
        if not self.n:
            return np.full(len(points), math.inf)
        return box_clearance(np.ascontiguousarray(points, dtype=float), self.centre, self.cos, self.sin, self.half,
                             self.top)

    def minima(self, points: FloatArray, sizes: NDArray[np.int64]) -> tuple[FloatArray, NDArray[np.int64]]:
        """For trajectories one after another in ``points`` (``sizes`` points
        each): each one's smallest `clearance` and the index in it of its first
        point inside a box (-1: none). Compiled
        (`planner._predict_numba.clearance_minima`): the monitor scores every
        escape by these at every guidance step; `minima_numpy` is the reference."""
        return clearance_minima(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(sizes, dtype=np.int64),
                                self.centre, self.cos, self.sin, self.half, self.top)

    def minima_numpy(self, trajectories: Sequence[FloatArray]) -> tuple[FloatArray, NDArray[np.int64]]:
        """`minima` of each trajectory given as its own (n, 3) array, from `clearance_numpy`."""
        mins, firsts = [], []
        for points in trajectories:
            d = self.clearance_numpy(np.asarray(points, dtype=float).reshape(-1, 3))
            mins.append(float(d.min()) if len(d) else math.inf)
            firsts.append(int(np.argmax(d <= 0.0)) if np.any(d <= 0.0) else -1)
        return np.array(mins, dtype=float), np.array(firsts, dtype=np.int64)

    def clearance_numpy(self, points: FloatArray) -> FloatArray:
        """`clearance` in numpy (the reference for the compiled one)."""
        if not self.n:
            return np.full(len(points), math.inf)
        de = points[:, 0:1] - self.centre[:, 0]
        dn = points[:, 1:2] - self.centre[:, 1]
        qx = np.maximum(np.abs(self.cos * de + self.sin * dn) - self.half[:, 0], 0.0)
        qy = np.maximum(np.abs(self.cos * dn - self.sin * de) - self.half[:, 1], 0.0)
        qz = np.maximum(points[:, 2:3] - self.top, 0.0)  # boxes stand on the ground: only the top counts
        qx *= qx
        qy *= qy
        qx += qy
        qz *= qz
        qx += qz
        return np.sqrt(qx.min(axis=1))


def shadowed(box: Box, viewer: FloatArray, depth_m: float) -> Box:
    """``box`` with each footprint side shorter than ``depth_m`` extended to
    ``depth_m`` on the side away from ``viewer`` (east, north): what may hide
    behind a face the range finder has seen."""
    length, width = box.size
    if length >= depth_m and width >= depth_m:
        return box
    c, s_ = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
    de, dn = viewer[0] - box.center[0], viewer[1] - box.center[1]
    along, across = c * de + s_ * dn, -s_ * de + c * dn  # the viewer in the box frame
    shift_l = 0.0 if length >= depth_m else -math.copysign((depth_m - length) / 2, along)
    shift_w = 0.0 if width >= depth_m else -math.copysign((depth_m - width) / 2, across)
    centre = (box.center[0] + c * shift_l - s_ * shift_w, box.center[1] + s_ * shift_l + c * shift_w)
    return Box(centre, (max(length, depth_m), max(width, depth_m)), box.height, box.yaw_deg)


# -- prediction -------------------------------------------------------------------------------------


@dataclass
class _Lateral:
    """Horizontal air-relative state of a prediction, with the airspeed."""

    x: float
    y: float
    heading: float
    bank: float
    v: float


def _wrap(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


def track_heading(model: FixedWingModel, s: _Lateral, v_target: float, wv: float, target: float | None,
                  turn: float, duration: float, dt: float, out_t: list[float], out_xy: list[tuple[float, float]],
                  t0: float, sample_s: float, settle: bool = False, turn_g: float = G) -> float:
    """Integrate the lateral loop for ``duration``: heading hold on ``target`` or,
    with ``target`` None, a hard turn (``turn`` = -1 left, +1 right), while the
    airspeed follows ``v_target`` with the autopilot's lag and the vertical rate
    is ``wv`` (the horizontal speed is what is left of the airspeed). Appends
    samples every ``sample_s`` to ``out_*``; returns the time reached. With
    ``settle`` it stops early, at a sample, once the bank is within 0.5° of its
    command, the airspeed within `SPEED_TOLERANCE_MPS` of its target (and,
    holding a heading, the heading within 0.5°): the rest is a circle or a
    straight line, which the callers write in closed form. The turn rate is
    ``turn_g`` tan φ / V (``turn_g`` = g × the monitor's turn factor)."""
    bmax = math.radians(model.max_bank_deg)
    rmax = math.radians(model.max_roll_rate_dps)
    tau = model.bank_time_constant_s
    keep = math.exp(-dt / model.airspeed_time_constant_s)
    tol = math.radians(0.5)
    t = t0
    n = max(1, round(duration / dt))
    every = max(1, round(sample_s / dt))
    x, y, heading, bank, v = s.x, s.y, s.heading, s.bank, s.v
    for k in range(1, n + 1):
        v += (v_target - v) * (1.0 - keep)
        if target is None:
            cmd = turn * bmax
            err = 0.0
        else:
            err = (target - heading + math.pi) % TWO_PI - math.pi
            cmd = max(-bmax, min(bmax, math.atan(model.heading_gain_per_s * v / G * err)))
        rate = max(-rmax, min(rmax, (cmd - bank) / tau))
        bank += rate * dt
        heading = (heading + turn_g * math.tan(bank) / v * dt) % TWO_PI
        vh = math.sqrt(max(v * v - wv * wv, 0.0))
        x += vh * math.sin(heading) * dt
        y += vh * math.cos(heading) * dt
        t += dt
        if k % every == 0:
            out_t.append(t)
            out_xy.append((x, y))
            if settle and abs(cmd - bank) < tol and abs(err) < tol and abs(v - v_target) < SPEED_TOLERANCE_MPS:
                break
    s.x, s.y, s.heading, s.bank, s.v = x, y, heading, bank, v
    return t


def _settled_turn(model: FixedWingModel, s: _Lateral, v: float, vh: float, turn: float, t0: float,
                  sample_s: float, turns: float = 1.0, turn_g: float = G) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closed form of a steady hard turn at maximum bank from ``s`` for
    ``turns`` full circles, sampled every ``sample_s``: (t, x, y)."""
    omega = turn * turn_g * math.tan(math.radians(model.max_bank_deg)) / v
    period = TWO_PI / abs(omega) * turns
    t = t0 + np.arange(1, math.ceil(period / sample_s) + 1) * sample_s
    psi = s.heading + omega * (t - t0)
    r = vh / omega
    return t, s.x + r * (math.cos(s.heading) - np.cos(psi)), s.y + r * (np.sin(psi) - math.sin(s.heading))


def _vertical(z0: float, w0: float, target: float, tau: float, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Altitude and vertical rate under a first-order response to ``target`` (Eq. 26's saturated command)."""
    decay = np.exp(-t / tau)
    return z0 + target * t + (w0 - target) * tau * (1.0 - decay), target + (w0 - target) * decay


@dataclass
class Prediction:
    """Sampled trajectories of the nominal prefix and of each escape."""

    names: list[str]
    points: list[FloatArray]  # one (N_i, 3) per escape, ground-relative ENU
    prefix: FloatArray  # (M, 3)


class Predictor:
    """Predicts the nominal prefix and the escapes from a snapshot.

    ``compiled`` (the default) runs `planner._predict_numba.predict_kernel`, the
    same arithmetic as the Python path compiled: the prediction runs at every
    guidance step and was the largest share of a flight's wall time. The Python
    path (``compiled=False``) stays as the reference the tests compare with."""

    def __init__(self, model: FixedWingModel, params: SafetyParams, compiled: bool = True) -> None:
        self.model = model
        self.params = params
        self.dt = 0.1
        self.compiled = compiled
        self._bmax = math.radians(model.max_bank_deg)
        self._rmax = math.radians(model.max_roll_rate_dps)
        self._tan_bmax = math.tan(math.radians(model.max_bank_deg))
        self._tol = math.radians(0.5)
        self._every = max(1, round(params.sample_s / self.dt))
        self.escape_airspeed_mps = escape_airspeed_mps(params, model)
        self.holds: dict[str, float] = {"climb": 0.0, **{
            climb_out_name(sign * deg): math.radians(sign * deg) for deg in params.climb_out_deg
            for sign in (-1.0, 1.0)}}
        """the escapes that hold a heading first, in the kernel's order: name -> offset from the current heading"""
        self.names: tuple[str, ...] = (*CODES[:4], *self.holds)
        """every escape's name, indexed by the kernel's codes"""
        self.turn_factor = model.turn_efficiency
        """the turn rate predicted is this × g tan φ / V: what the aircraft is seen to turn (`TurnRateMonitor`)"""
        self._speed_keep = math.exp(-self.dt / model.airspeed_time_constant_s)
        # the roll-in ends once bank and airspeed have settled: 3 s for the bank, up to 5 τ_V for the airspeed
        self._n_roll = max(1, round((3.0 + 5.0 * model.airspeed_time_constant_s) / self.dt))
        horizon = params.nominal_horizon_s
        self._n_prefix = max(1, round(horizon / self.dt)) if horizon > 0.0 else 0
        self._every_prefix = max(1, round(min(params.sample_s, horizon) / self.dt)) if horizon > 0.0 else 1

    def hold_s(self, name: str) -> float:
        """How long the hold escape ``name`` holds its heading before its loiter
        circle: ``climb_straight_s`` plus the time to turn to that heading at
        maximum bank and the escape airspeed (at the turn rate seen), rounded up
        to the sample spacing: the prediction's straight part ends on a sample,
        so the command switches to the circle when the prediction does."""
        offset = self.holds[name]
        if offset == 0.0:
            return self.params.climb_straight_s
        omega = G * self.turn_factor * self._tan_bmax / self.escape_airspeed_mps
        step = self.params.sample_s
        return math.ceil((self.params.climb_straight_s + abs(offset) / omega) / step - 1e-9) * step

    def _hold_plan(self, climb_left_s: float | None, only: str | None, hold: tuple[str, float] | None,
                   climb_outs: bool = True, fixed: bool = True) -> list[tuple[int, float, float, float]]:
        """The hold escapes to predict: (code, offset from the heading after the
        prefix, absolute heading held instead or NaN, seconds held). The one in
        progress (``hold``'s name, else ``climb``) holds for ``climb_left_s``, a
        ``climb_out`` one on the heading it set out on (``hold``'s heading).
        Without ``climb_outs``, ``climb`` alone; without ``fixed``, no ``climb``."""
        in_progress = hold[0] if hold is not None else "climb"
        plan = []
        for k, (name, offset) in enumerate(self.holds.items()):
            if (only is not None and only != name) or (k > 0 and not climb_outs) or (k == 0 and not fixed):
                continue
            absolute, duration = math.nan, self.hold_s(name)
            if climb_left_s is not None and name == in_progress:
                duration = max(climb_left_s, 0.0)
                if hold is not None:
                    absolute = hold[1]
            plan.append((4 + k, offset, absolute, duration))
        return plan

    def predict(self, snap: Snapshot, wind: FloatArray, nominal: tuple[float, float] | None,
                climb_left_s: float | None = None, only: str | None = None,
                hold: tuple[str, float] | None = None, climb_outs: bool = True, fixed: bool = True) -> Prediction:
        """Trajectories (ENU, wind drift included) of: the nominal reference for
        ``nominal_horizon_s`` (``nominal`` = (heading, vrate); None: no prefix),
        then each escape (or only the one named ``only``). ``climb_left_s``
        overrides the straight time of the hold escape in progress: ``climb``,
        or ``hold``'s (name, heading it holds). Without ``climb_outs`` the
        ``climb_out`` escapes are left out, without ``fixed`` the five others."""
        if not self.compiled:
            return self._predict_python(snap, wind, nominal, climb_left_s, only, hold, climb_outs, fixed)
        prefix, points, sizes, codes = self.predict_arrays(snap, wind, nominal, climb_left_s, only, hold, climb_outs,
                                                           fixed)
        pieces = np.split(points, np.cumsum(sizes)[:-1]) if len(sizes) else []  # none asked: none, not one empty
        return Prediction([self.names[c] for c in codes], pieces, prefix)

    def predict_arrays(self, snap: Snapshot, wind: FloatArray, nominal: tuple[float, float] | None,
                       climb_left_s: float | None = None, only: str | None = None,
                       hold: tuple[str, float] | None = None, climb_outs: bool = True, fixed: bool = True
                       ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64]]:
        """`predict` compiled, as the kernel returns it: the prefix (M, 3), every
        trajectory's points one after another (N, 3), their sizes and their
        names' indices in `names` (the monitor reads the clearances straight
        from these)."""
        m, p = self.model, self.params
        plan = self._hold_plan(climb_left_s, only, hold, climb_outs, fixed)
        hold_codes = np.array([c for c, _, _, _ in plan], dtype=np.int64)
        hold_offsets = np.array([o for _, o, _, _ in plan], dtype=float)
        hold_abs = np.array([a for _, _, a, _ in plan], dtype=float)
        hold_durations = np.array([d for _, _, _, d in plan], dtype=float)
        hold_n = np.array([max(1, round(d / self.dt)) for d in hold_durations], dtype=np.int64)
        has_nominal = nominal is not None and p.nominal_horizon_s > 0.0
        heading, vrate = nominal if nominal is not None else (0.0, 0.0)
        position = snap.position_m
        wind_e, wind_n = float(wind[0]), float(wind[1])
        prefix, points, sizes, codes = predict_kernel(
            self._bmax, self._rmax, m.bank_time_constant_s, m.heading_gain_per_s, self._tol, self._tan_bmax,
            m.vrate_limit_mps, m.vrate_time_constant_s, self.dt, max(snap.airspeed_mps, 1.0), snap.heading_rad,
            snap.bank_rad, float(position[2]), snap.vrate_mps, float(position[0]), float(position[1]),
            wind_e, wind_n, has_nominal, float(heading), float(vrate), self._n_prefix, self._every_prefix,
            p.sample_s, self._n_roll, self._every, fixed and only in (None, "hard_left", "climb_left"),
            fixed and only in (None, "hard_right", "climb_right"), hold_codes, hold_offsets, hold_abs,
            hold_durations, hold_n, self.escape_airspeed_mps, self._speed_keep, SPEED_TOLERANCE_MPS,
            G * self.turn_factor)
        return prefix, points, sizes, codes

    def _predict_python(self, snap: Snapshot, wind: FloatArray, nominal: tuple[float, float] | None,
                        climb_left_s: float | None = None, only: str | None = None,
                        hold: tuple[str, float] | None = None, climb_outs: bool = True, fixed: bool = True
                        ) -> Prediction:
        """`predict` in Python: the reference the compiled kernel is tested against."""
        m, p = self.model, self.params
        v = max(snap.airspeed_mps, 1.0)
        ve = self.escape_airspeed_mps
        turn_g = G * self.turn_factor
        vl = m.vrate_limit_mps
        tau = m.vrate_time_constant_s
        lat = _Lateral(0.0, 0.0, snap.heading_rad, snap.bank_rad, v)
        t0, z0, w0 = 0.0, float(snap.position_m[2]), snap.vrate_mps
        prefix_t: list[float] = []
        prefix_xy: list[tuple[float, float]] = []
        if nominal is not None and p.nominal_horizon_s > 0.0:
            heading, vrate = nominal
            vrate = max(-vl, min(vl, vrate))
            t0 = track_heading(m, lat, v, vrate, heading, 0.0, p.nominal_horizon_s, self.dt, prefix_t, prefix_xy, 0.0,
                               min(p.sample_s, p.nominal_horizon_s), turn_g=turn_g)
            tp = np.array(prefix_t)
            zp, wp = _vertical(z0, w0, vrate, tau, tp)
            prefix = np.column_stack((np.array(prefix_xy).reshape(-1, 2), zp))
            z0, w0 = float(zp[-1]), float(wp[-1])
        else:
            prefix = np.zeros((0, 3))
        names: list[str] = []
        trajs: list[tuple[FloatArray, FloatArray, FloatArray, float, float]] = []  # t, x, y, vrate target, t_start
        roll_in = self._n_roll * self.dt  # at most: the bank settles in 3 s, the airspeed in the rest

        def hard_turn(start: _Lateral, wv: float, turn: float, t_start: float, tl: list[float],
                      xy: list[tuple[float, float]]) -> tuple[FloatArray, FloatArray, FloatArray]:
            s = _Lateral(start.x, start.y, start.heading, start.bank, start.v)
            t1 = track_heading(m, s, ve, wv, None, turn, roll_in, self.dt, tl, xy, t_start, p.sample_s, True, turn_g)
            ts, xs, ys = _settled_turn(m, s, s.v, math.sqrt(max(s.v * s.v - wv * wv, 0.0)), turn, t1, p.sample_s,
                                       turn_g=turn_g)
            return (np.concatenate((tl, ts)), np.concatenate((np.array(xy).reshape(-1, 2)[:, 0], xs)),
                    np.concatenate((np.array(xy).reshape(-1, 2)[:, 1], ys)))

        for name, turn in (("hard_left", -1.0), ("hard_right", 1.0)):
            if not fixed or (only is not None and only not in (name, "climb" + name[4:])):
                continue
            for escape, wv in ((name, 0.0), ("climb" + name[4:], vl)):
                tt, xx, yy = hard_turn(lat, wv, turn, t0, [], [])
                names.append(escape)
                trajs.append((tt, xx, yy, wv, t0))
        for code, offset, absolute, duration in self._hold_plan(climb_left_s, only, hold, climb_outs, fixed):
            target = lat.heading + offset if math.isnan(absolute) else absolute
            s = _Lateral(lat.x, lat.y, lat.heading, lat.bank, lat.v)
            tl: list[float] = []
            xy: list[tuple[float, float]] = []
            t1 = t0
            if duration > 0.0:
                n_straight = max(1, round(duration / self.dt))
                t1 = track_heading(m, s, ve, vl, target, 0.0, n_straight * self.dt, self.dt, tl, xy, t0, p.sample_s,
                                   True, turn_g)
                rest = t0 + duration - t1
                if rest > 1e-9:  # settled: straight on at the escape's airspeed
                    vh = math.sqrt(max(s.v * s.v - vl * vl, 0.0))
                    k = np.arange(1, math.ceil(rest / p.sample_s - 1e-9) + 1) * p.sample_s
                    tl += list(t1 + k)
                    xy += list(zip(s.x + vh * math.sin(s.heading) * k, s.y + vh * math.cos(s.heading) * k,
                                   strict=True))
                    s.x, s.y = xy[-1]
                    t1 = tl[-1]
            for turn in (-1.0, 1.0):
                tt, xx, yy = hard_turn(s, vl, turn, t1, list(tl), list(xy))
                names.append(self.names[code])
                trajs.append((tt, xx, yy, vl, t0))
        wind_xy = np.asarray(wind, dtype=float)[:2]
        origin = np.asarray(snap.position_m, dtype=float)
        points = []
        for t, x, y, target, ts0 in trajs:
            z, _ = _vertical(z0, w0, target, tau, t - ts0)
            points.append(np.column_stack((origin[0] + x + wind_xy[0] * t, origin[1] + y + wind_xy[1] * t, z)))
        if len(prefix):
            tp = np.array(prefix_t)
            prefix = np.column_stack((origin[0] + prefix[:, 0] + wind_xy[0] * tp,
                                      origin[1] + prefix[:, 1] + wind_xy[1] * tp, prefix[:, 2]))
        return Prediction(names, points, prefix)


def _keeps(score: float) -> str:
    """An escape's score (`SafetyMonitor.escape_clearances`) in words."""
    if score >= 0.0:
        return f"keeps {score:.1f} m"
    if score <= -ENTRY_SCORE_S:
        return "enters a known box now"
    return f"enters a known box in {score + ENTRY_SCORE_S:.1f} s"


# -- the monitor ------------------------------------------------------------------------------------


@dataclass
class SafetyCounters:
    checks: int = 0
    emergencies: int = 0  # escapes started from the nominal
    switches: int = 0  # escape changed during an emergency
    no_clear_escape: int = 0  # checks where no escape kept the margin (the best was flown anyway)
    escape_steps: dict[str, int] = field(default_factory=dict)
    turn_ratio: float = 1.0  # heading rate seen in banked flight / g tan φ / V, smoothed


class SafetyMonitor:
    """The gatekeeper: see the module docstring."""

    def __init__(self, params: SafetyParams | None = None, model: FixedWingModel | None = None,
                 seen: Callable[[FloatArray], NDArray[np.bool_]] | None = None) -> None:
        self.params = params or SafetyParams()
        self.model = model or self.params.model or FixedWingModel()
        self.predictor = Predictor(self.model, self.params)
        self.manoeuvre = ""
        self.counters = SafetyCounters(turn_ratio=self.model.turn_efficiency)
        self._boxes_key: tuple[Box, ...] | None = None
        self._arrays = BoxArrays([])
        self._raw = BoxArrays([])
        self._release_since: float | None = None
        self._escape_start_t = 0.0
        self._escape_heading = 0.0
        self._wind = np.zeros(3)
        self._wind_t: float | None = None
        self._climb_turn = "climb_left"
        self._hold_s = self.params.climb_straight_s  # the hold escape in progress holds its heading this long
        self.seen = seen
        """which points (N, 2+) lie over cells the range finder has swept (`planner.local_map.LocalMap.swept_at`,
        given by the mission); None: none known, and no climb-out lets the field fly on"""
        self._turn_last: tuple[float, float, float] | None = None  # t, heading, bank of the last snapshot

    # wind: the mean drift, from ground velocity minus air velocity, smoothed over ~5 s
    def _update_wind(self, t: float, snap: Snapshot) -> None:
        if snap.ground_velocity_mps is None:
            return
        w = np.asarray(snap.ground_velocity_mps, dtype=float) - snap.air_velocity()
        w[2] = 0.0
        if self._wind_t is None:
            self._wind = w
        else:
            a = min(1.0, max(t - self._wind_t, 0.0) / 5.0)
            self._wind = self._wind + a * (w - self._wind)
        self._wind_t = t

    def _update_turn(self, t: float, snap: Snapshot) -> None:
        """The turn factor the predictor uses (``learn_turn_rate``): between two
        snapshots at most 0.5 s apart, both banked beyond 15° the same way, the
        heading rate over g tan φ / V (air-relative, so wind does not enter),
        smoothed over 10 s of such flight; below ``TURN_TRUST`` the predictor
        turns at that ratio of the model's rate."""
        last, self._turn_last = self._turn_last, (t, snap.heading_rad, snap.bank_rad)
        if not self.params.learn_turn_rate or last is None:
            return
        dt = t - last[0]
        bank = 0.5 * (snap.bank_rad + last[2])
        if not (0.0 < dt <= 0.5) or min(abs(snap.bank_rad), abs(last[2])) < TURN_MIN_BANK_RAD \
                or snap.bank_rad * last[2] <= 0.0:
            return
        expected = G * math.tan(bank) / max(snap.airspeed_mps, 1.0)
        ratio = ((snap.heading_rad - last[1] + math.pi) % TWO_PI - math.pi) / dt / expected
        if not 0.0 < ratio < 2.0:
            return
        c = self.counters
        c.turn_ratio += min(1.0, dt / TURN_SMOOTHING_S) * (ratio - c.turn_ratio)
        self.predictor.turn_factor = 1.0 if c.turn_ratio >= TURN_TRUST else max(c.turn_ratio, TURN_FACTOR_MIN)

    @property
    def wind(self) -> FloatArray:
        return self._wind.copy()

    def _set_boxes(self, boxes: Sequence[Box], position: FloatArray) -> None:
        key = tuple(boxes)
        if key != self._boxes_key:
            self._boxes_key = key
            self._raw = BoxArrays(boxes)
        self._arrays = self._raw.conservative(position, self.params.shadow_depth_m, self.params.bridge_m,
                                              self.model.wingspan_m)

    def escape_clearances(self, snap: Snapshot, nominal: tuple[float, float] | None,
                          climb_left_s: float | None = None, only: str | None = None,
                          hold: tuple[str, float] | None = None, climb_outs: bool = True
                          ) -> tuple[float, dict[str, float]]:
        """Clearance (beyond the expanded known boxes) of the nominal prefix and
        of each escape after it (the best of a hold escape's two circles); with
        ``only``, of that escape (and perhaps a few more); ``climb_left_s``,
        ``hold`` and ``climb_outs`` as `Predictor.predict`.

        An escape that enters a known box scores ``entry_s - ENTRY_SCORE_S`` (negative)
        instead of its clearance 0, where ``entry_s`` is when it would enter: when
        every escape fails, the one that stays out longest is flown (it leaves the
        most time for the map to show a way out), not the first of equals."""
        if self.predictor.compiled:
            prefix, points, sizes, codes = self.predictor.predict_arrays(snap, self._wind, nominal, climb_left_s, only,
                                                                         hold, climb_outs)
            names = [self.predictor.names[c] for c in codes]
            n0 = len(prefix)
            mins, firsts = self._arrays.minima(points, sizes)
            prefix_min, prefix_first = self._arrays.minima(prefix, np.array([n0], dtype=np.int64))
        else:
            pred = self.predictor.predict(snap, self._wind, nominal, climb_left_s, only, hold, climb_outs)
            names = pred.names
            n0 = len(pred.prefix)
            mins, firsts = self._arrays.minima_numpy(pred.points)
            prefix_min, prefix_first = self._arrays.minima_numpy([pred.prefix])
        prefix_clear = float(prefix_min[0]) if n0 else float(self._arrays.clearance(
            np.asarray(snap.position_m, dtype=float)[None])[0])
        sample_s = self.params.sample_s
        prefix_s = self.params.nominal_horizon_s if n0 else 0.0
        if prefix_clear <= 0.0:  # the prefix (or the aircraft now) is in a box: every escape enters as early
            entry_s = (int(prefix_first[0]) + 1) * min(sample_s, prefix_s) if n0 else 0.0
            return prefix_clear, dict.fromkeys(names, entry_s - ENTRY_SCORE_S)
        out: dict[str, float] = {}
        for name, c, first in zip(names, mins.tolist(), firsts.tolist(), strict=True):
            score = prefix_s + (first + 1) * sample_s - ENTRY_SCORE_S if c <= 0.0 else min(c, prefix_clear)
            out[name] = max(out.get(name, -math.inf), score)
        return prefix_clear, out

    def _escape_command(self, name: str, snap: Snapshot, t: float) -> tuple[float, float, float]:
        vl = self.model.vrate_limit_mps
        slow = self.predictor.escape_airspeed_mps
        if name in self.predictor.holds and t - self._escape_start_t < self._hold_s:
            return self._escape_heading, vl, slow
        if name in self.predictor.holds:  # the straight part is over: turn to the clearer side, chosen at entry
            name = self._climb_turn
        turn = -1.0 if name.endswith("left") else 1.0
        vrate = vl if name.startswith("climb") else 0.0
        return (snap.heading_rad + turn * 0.5 * math.pi) % TWO_PI, vrate, slow

    def _climb_side(self, snap: Snapshot, name: str) -> str:
        """Which way the hold escape ``name``, starting now, turns after its straight part: the clearer circle."""
        pred = self.predictor.predict(snap, self._wind, None, only=name)
        left, right = (float(self._arrays.clearance(p).min()) for p in pred.points[-2:])
        return "climb_left" if left >= right else "climb_right"

    def step(self, t: float, snap: Snapshot, nominal: tuple[float, float, float], boxes: Sequence[Box],
             nominal_valid: bool = True) -> Decision:
        """One guidance step: ``nominal`` = (heading, vrate, airspeed) from the field;
        ``nominal_valid`` False (no field for the known boxes) fails the check."""
        p = self.params
        heading, vrate, airspeed = nominal
        self._update_wind(t, snap)
        self._update_turn(t, snap)
        self._set_boxes(boxes, np.asarray(snap.position_m, dtype=float))
        self.counters.checks += 1
        if not p.enabled or not self._arrays.n:
            return self._nominal(nominal, "no known obstacle" if p.enabled else "monitor off")
        escaping = bool(self.manoeuvre)
        need = p.margin_m + (p.release_margin_m if escaping else 0.0)
        if nominal_valid:
            _, after = self.escape_clearances(snap, (heading, vrate), climb_outs=False)
            best_after = max(after.values())
            if best_after < need:  # no circle close by: a climb-out over ground the range finder has seen will do
                best_after = max(best_after, self._seen_climb_out(snap, (heading, vrate)))
        else:
            best_after = -math.inf
        if best_after >= need:
            if not escaping:
                return Decision(heading, vrate, airspeed, "", None, best_after)
            if self._release_since is None:
                self._release_since = t
            if t - self._release_since >= p.release_s - 1e-9:
                return self._nominal(nominal, f"nominal reference leaves an escape with {best_after:.1f} m")
        else:
            self._release_since = None
        # an escape flies: keep the current one while it holds, else the clearest
        if self.manoeuvre in self.predictor.holds and t - self._escape_start_t >= self._hold_s:
            self.manoeuvre = self._climb_turn  # its straight part is over: it is that climbing circle now
        holding = self.manoeuvre in self.predictor.holds
        left_s = max(self._hold_s - (t - self._escape_start_t), 0.0) if holding else None
        hold = (self.manoeuvre, self._escape_heading) if holding and self.manoeuvre != "climb" else None
        _, now = self.escape_clearances(snap, None, left_s, self.manoeuvre or None, hold)
        if self.manoeuvre and now[self.manoeuvre] < p.margin_m:  # the one flying no longer holds: look at all
            _, now = self.escape_clearances(snap, None, left_s, None, hold)
        best = max(now, key=lambda k: now[k])
        event = None
        if not escaping:
            self._start(best, t, snap)
            self.counters.emergencies += 1
            why = (f"nominal reference leaves no escape with {p.margin_m:g} m (best after "
                   f"{p.nominal_horizon_s:g} s: {_keeps(best_after)})" if nominal_valid
                   else "no valid field for the known boxes")
            event = SafetyEvent("emergency", best, f"{why}; escape {_keeps(now[best])}", "alarm")
        elif now[self.manoeuvre] < p.margin_m and now[best] > now[self.manoeuvre] + p.switch_margin_m:
            old = self.manoeuvre
            self._start(best, t, snap)
            self.counters.switches += 1
            event = SafetyEvent("emergency", best, f"{old} {_keeps(now[old])}: {best} {_keeps(now[best])}",
                                "alarm")
        if now[self.manoeuvre] < p.margin_m:
            self.counters.no_clear_escape += 1
        self.counters.escape_steps[self.manoeuvre] = self.counters.escape_steps.get(self.manoeuvre, 0) + 1
        h, w, a = self._escape_command(self.manoeuvre, snap, t)
        return Decision(h, w, a, self.manoeuvre, event, max(now[self.manoeuvre], 0.0))

    def _seen_climb_out(self, snap: Snapshot, nominal: tuple[float, float]) -> float:
        """The best clearance, after the nominal prefix, of the climb-outs whose
        turn and straight part (up to their loiter circle) lie over cells the
        range finder has swept (`seen`; none without it). A climb-out reaches
        three times as far as a circle flown from here, into ground the map may
        not know: accepting the field on one that crossed unswept cells led an
        evaluation flight (seed 222) between two faces still being mapped."""
        if self.seen is None or len(self.predictor.holds) < 2:
            return -math.inf
        pred = self.predictor.predict(snap, self._wind, nominal, fixed=False)  # the climb-outs alone
        prefix_clear = float(self._arrays.clearance(pred.prefix).min()) if len(pred.prefix) else math.inf
        best = -math.inf
        for name, points in zip(pred.names, pred.points, strict=True):
            straight = math.ceil(self.predictor.hold_s(name) / self.params.sample_s)
            if not bool(np.all(self.seen(points[:straight]))):
                continue
            best = max(best, min(float(self._arrays.clearance(points).min()), prefix_clear))
        return best

    def _start(self, name: str, t: float, snap: Snapshot) -> None:
        self.manoeuvre = name
        self._escape_start_t = t
        self._escape_heading = snap.heading_rad % TWO_PI
        self._release_since = None
        if name in self.predictor.holds:
            self._escape_heading = (snap.heading_rad + self.predictor.holds[name]) % TWO_PI
            self._hold_s = self.predictor.hold_s(name)
            self._climb_turn = self._climb_side(snap, name)

    def _nominal(self, nominal: tuple[float, float, float], why: str) -> Decision:
        event = None
        if self.manoeuvre:
            event = SafetyEvent("emergency_cleared", "", f"back to the field after {self.manoeuvre}: {why}", "info")
        self.manoeuvre = ""
        self._release_since = None
        return Decision(*nominal, "", event)
