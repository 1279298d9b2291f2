"""What the bridge sends an autopilot for one panelnav command: pure
functions and small state machines, no I/O (the link lives in
`bridge.mavlink_bridge`).

ArduPlane, in GUIDED (facts from `ArduPlane/GCS_MAVLink_Plane.cpp`,
`mode_guided.cpp`):
- MAV_CMD_GUIDED_CHANGE_HEADING: param1 heading type (1 = heading), param2
  degrees in [0, 360) — 360 is DENIED —, param3 the lateral-acceleration
  limit in m/s² (bank limit = atan(param3 / g); 0 is clamped to 0.05 and the
  aircraft hardly turns), so we send g·tan(bank limit).
- MAV_CMD_GUIDED_CHANGE_ALTITUDE: target altitude in z (0 and -1 DENIED),
  frame relative to home here. param3 is sent as 0: measured on ArduPlane
  SITL V4.7.0-dev, a non-zero param3 re-slews the target from the current
  altitude at every loop (a climb of 113–312 m asked gave 8–14 m), while 0
  takes the target at once. A vertical rate therefore becomes a client-side
  ramp (`AltitudeRamp`): the bridge moves the target at the commanded rate.
- MAV_CMD_GUIDED_CHANGE_SPEED: param1 0 = airspeed, param2 m/s (outside
  AIRSPEED_MIN..MAX DENIED).
All three only in GUIDED (FAILED otherwise); a mode change clears them.

PX4 fixed wing: DO_REPOSITION (what MAVSDK's ``goto_location`` sends) to a
point one look-ahead along the reference heading, at the altitude the
vertical rate reaches by then; PX4 switches to Hold and flies there, and the
point is re-sent as the aircraft moves (`reposition_ahead`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from pymavlink import mavutil

mav = mavutil.mavlink
G = 9.80665
MIN_TARGET_ALTITUDE_M = 5.0
"""Altitude targets are never below this above home: ArduPlane DENIES 0 (and
-1), and a target in the ground is never what a vertical rate meant."""


@dataclass(frozen=True)
class CommandInt:
    """The fields of one COMMAND_INT (target ids are added by the sender)."""

    command: int
    frame: int = mav.MAV_FRAME_GLOBAL
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.param1, self.param2, self.param3, self.z))


def heading_degrees(heading_rad: float) -> float:
    """Degrees in [0, 360): 360 itself is DENIED by ArduPlane, so rounding up to it wraps to 0."""
    deg = math.degrees(heading_rad) % 360.0
    return 0.0 if deg >= 360.0 else deg


def change_heading(heading_rad: float, bank_limit_rad: float) -> CommandInt:
    return CommandInt(mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_FRAME_GLOBAL, 1.0, heading_degrees(heading_rad),
                      G * math.tan(bank_limit_rad))


def change_altitude(up_m: float) -> CommandInt:
    """Target ``up_m`` above home (never below `MIN_TARGET_ALTITUDE_M`), taken at once (param3 = 0)."""
    z = max(up_m, MIN_TARGET_ALTITUDE_M)
    return CommandInt(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0.0, 0.0, 0.0, z=z)


def change_speed(airspeed_mps: float) -> CommandInt:
    return CommandInt(mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_FRAME_GLOBAL, 0.0, airspeed_mps, 0.0)


def reposition_ahead(lat_deg: float, lon_deg: float, alt_amsl_m: float, change_mode: bool = True) -> CommandInt:
    """PX4: DO_REPOSITION to a point, ground speed and yaw unchanged; ``change_mode``
    lets PX4 switch to Hold for it (without it, PX4 moves its Hold point but
    leaves any other mode alone). z is AMSL: PX4 1.15 reads it so whatever the frame."""
    flags = float(mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) if change_mode else 0.0
    return CommandInt(mav.MAV_CMD_DO_REPOSITION, mav.MAV_FRAME_GLOBAL, -1.0, flags, 0.0, math.nan,
                      round(lat_deg * 1e7), round(lon_deg * 1e7), alt_amsl_m)


def px4_moves_hold_point(c: CommandInt) -> bool:
    """Whether ``c`` is a DO_REPOSITION without the change-mode flag. PX4 1.15's
    Commander answers every such one UNSUPPORTED (it only handles the mode
    switch) while its Navigator, reading the same command, moves the Hold point
    there (`commander/Commander.cpp`, `navigator/navigator_main.cpp`): for it
    UNSUPPORTED is the normal answer, not a refusal (measured on PX4 SITL:
    the aircraft follows each one)."""
    change_mode = int(mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    return c.command == mav.MAV_CMD_DO_REPOSITION and (int(c.param2) & change_mode) == 0


class AltitudeRamp:
    """A vertical rate as a moving altitude target.

    The reference altitude integrates the commanded rate in vehicle time,
    starting from where the aircraft is; the target sent is the reference one
    ``lookahead_s`` ahead. Because the reference moves at the commanded rate,
    the autopilot's altitude loop settles on that rate whatever its own gain
    (anchoring each target on the current altitude instead would give a rate
    of lookahead / the autopilot's time constant × the command). The
    reference never leads the aircraft by more than ``max_lead_m``, so an
    aircraft that cannot follow (climb limit, stall protection) is not left
    chasing a target far away.
    """

    def __init__(self, lookahead_s: float = 2.0, max_lead_m: float = 15.0) -> None:
        self.lookahead_s = lookahead_s
        self.max_lead_m = max_lead_m
        self._ref: float | None = None
        self._t: float | None = None

    def reset(self) -> None:
        self._ref = self._t = None

    def target(self, t: float, altitude_m: float, vrate_mps: float) -> float:
        if self._ref is None or self._t is None or t < self._t:
            self._ref, self._t = altitude_m, t
        self._ref += vrate_mps * (t - self._t)
        self._t = t
        self._ref = min(max(self._ref, altitude_m - self.max_lead_m), altitude_m + self.max_lead_m)
        return self._ref + vrate_mps * self.lookahead_s


class RateCheck:
    """Does the achieved vertical rate follow the commanded one? Over a
    window of vehicle time, compare the mean climb rate from telemetry with the
    mean command; a persistent gap larger than ``tolerance_mps`` plus half the
    command is reported once until it closes again."""

    def __init__(self, window_s: float = 6.0, tolerance_mps: float = 0.5) -> None:
        self.window_s = window_s
        self.tolerance_mps = tolerance_mps
        self._samples: deque[tuple[float, float, float]] = deque()
        self.failing = False

    def add(self, t: float, altitude_m: float, commanded_mps: float) -> bool | None:
        """Add a sample; returns True when the check starts failing, False when
        it recovers, None otherwise."""
        s = self._samples
        if s and t < s[-1][0]:
            s.clear()
        s.append((t, altitude_m, commanded_mps))
        while s and t - s[0][0] > self.window_s:
            s.popleft()
        span = s[-1][0] - s[0][0]
        if span < 0.8 * self.window_s:
            return None
        achieved = (s[-1][1] - s[0][1]) / span
        commanded = sum(c for _, _, c in s) / len(s)
        gap = abs(achieved - commanded) > self.tolerance_mps + 0.5 * abs(commanded)
        if gap != self.failing:
            self.failing = gap
            return gap
        return None
