"""Autopilot emulator with the Piccolo interface the paper uses (Sec. 3.4):
heading, vertical-rate and indicated-airspeed commands.

It validates every command (finite, heading in [0, 2π), |vertical rate| within
the aircraft's limit, airspeed between stall + margin and maximum) and refuses
the rest with a reason, keeping the previous command. Without a command for
``lost_link_s`` it loiters around where it was, at that altitude, as an
autopilot does on lost link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.aircraft import AircraftParams, AircraftState


@dataclass(frozen=True)
class Command:
    """Autopilot references: heading clockwise from North, climb rate, IAS."""

    heading_rad: float
    vrate_mps: float
    airspeed_mps: float


@dataclass(frozen=True)
class CommandResult:
    accepted: bool
    reason: str = ""


class AutopilotMode(Enum):
    """The emulator's modes, named as ArduPlane names the same behaviour, so
    `State.mode` speaks one vocabulary whether the simulator publishes it
    itself or an autopilot reports it through the MAVLink bridge."""

    TRACK = "GUIDED"  # following the last accepted command
    LOITER = "LOITER"  # lost link: circling the point where the link was lost


class AutopilotEmulator:
    def __init__(self, params: AircraftParams, initial: Command, lost_link_s: float = 3.0) -> None:
        self.params = params
        self.command = initial
        self.lost_link_s = lost_link_s
        self.mode = AutopilotMode.TRACK
        self.rejected = 0
        self.last_reason = ""
        self._last_command_t: float | None = None
        self._loiter_centre: NDArray[np.float64] | None = None
        self._loiter_altitude = 0.0

    def submit(self, command: Command, t: float) -> CommandResult:
        """Accept ``command`` at vehicle time ``t`` if valid; otherwise keep the old one."""
        reason = self._check(command)
        if reason:
            self.rejected += 1
            self.last_reason = reason
            return CommandResult(False, reason)
        self.command = command
        self._last_command_t = t
        self.mode = AutopilotMode.TRACK
        return CommandResult(True)

    def _check(self, c: Command) -> str:
        p = self.params
        values = (c.heading_rad, c.vrate_mps, c.airspeed_mps)
        if not all(isinstance(v, float | int) and math.isfinite(v) for v in values):
            return f"non-finite command {values}"
        if not 0.0 <= c.heading_rad < 2.0 * math.pi:
            return f"heading {c.heading_rad!r} rad outside [0, 2π)"
        if abs(c.vrate_mps) > p.vrate_limit_mps + 1e-9:
            return f"vertical rate {c.vrate_mps!r} m/s beyond ±{p.vrate_limit_mps}"
        if not p.min_airspeed_mps - 1e-9 <= c.airspeed_mps <= p.max_speed_mps:
            return f"airspeed {c.airspeed_mps!r} m/s outside [{p.min_airspeed_mps}, {p.max_speed_mps}]"
        return ""

    def targets(self, state: AircraftState) -> Command:
        """What the inner loops track now: the last command, or the loiter."""
        lost = self._last_command_t is not None and state.t - self._last_command_t > self.lost_link_s
        if lost and self.mode is not AutopilotMode.LOITER:
            self.mode = AutopilotMode.LOITER
            self._loiter_centre = state.position[:2].copy()
            self._loiter_altitude = float(state.position[2])
        if self.mode is AutopilotMode.LOITER:
            return self._loiter_command(state)
        return self.command

    def _loiter_command(self, state: AircraftState) -> Command:
        assert self._loiter_centre is not None
        return loiter_command(self.params, self._loiter_centre, self._loiter_altitude, state)


def loiter_command(params: AircraftParams, centre: NDArray[np.float64], altitude_m: float,
                   state: AircraftState) -> Command:
    """Clockwise circle of 1.5 minimum turn radii about ``centre`` (east, north)
    at ``altitude_m``: what the emulator flies on lost link, and what the
    MAVLink face flies in LOITER."""
    radius = 1.5 * params.min_turn_radius_m()
    rel = state.position[:2] - centre
    dist = float(np.hypot(*rel))
    bearing_out = math.atan2(rel[0], rel[1])  # from the centre to the aircraft
    # clockwise circle: tangent is bearing_out + 90°, corrected towards the radius
    correction = math.atan2(dist - radius, radius)
    heading = (bearing_out + 0.5 * math.pi + correction) % (2 * math.pi)
    vrate = max(-params.vrate_limit_mps, min(params.vrate_limit_mps, 0.2 * (altitude_m - state.position[2])))
    return Command(heading, vrate, params.cruise_airspeed_mps)
