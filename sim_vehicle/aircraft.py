"""A fixed-wing aircraft with its autopilot's inner loops, good enough for the
paper's effects: coordinated turns limited in bank and roll rate, a lagged and
saturated vertical rate, an airspeed held with a first-order lag.

Kinematics (ENU, heading clockwise from North, air-relative):

    turn rate      ψ̇ = η g tan φ / V                     (coordinated turn: η = 1)
    bank           φ̇ = clip((φ_cmd - φ) / τ_φ, ±p_max),   φ_cmd = clip(atan(k_ψ Δψ V / g), ±φ_max)
                   (a turn of more than 120° keeps the direction it started in)
    vertical rate  ḣ → clip(ḣ_cmd, ±ḣ_max) with time constant τ_h
    airspeed       V → clip(V_cmd, V_stall + margin, V_max) with time constant τ_V,
                   steering the indicated airspeed (air speed seen through the gust)
    ground velocity = air velocity + wind (mean + turbulence)

The minimum turn radius follows: R_min = V² / (g tan φ_max).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from sim_vehicle._dynamics_numba import aircraft_step

G = 9.80665

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class AircraftParams(Params, frozen=True):
    """An aircraft and its autopilot's inner-loop limits (`configs/aircraft/*.yaml`)."""

    name: str
    wingspan_m: Positive
    stall_speed_mps: Positive
    max_speed_mps: Positive
    cruise_airspeed_mps: Positive
    stall_margin_mps: Annotated[float, msgspec.Meta(ge=0.0)] = 3.0
    max_bank_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=80.0)] = 30.0
    max_roll_rate_dps: Positive = 45.0
    bank_time_constant_s: Positive = 0.5
    heading_gain_per_s: Positive = 0.5
    vrate_limit_mps: Positive = 3.3
    vrate_time_constant_s: Positive = 1.5
    airspeed_time_constant_s: Positive = 3.0
    turn_efficiency: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0
    """η: the turn rate for a bank over the coordinated g tan φ / V. 1 for the
    paper's aircraft; an airframe that slips in its turns flies less (ArduPlane
    SITL's plane model: 0.70 at 30° of bank, measured), which lets `fly`
    reproduce what a real autopilot does in a tight place."""

    @property
    def min_airspeed_mps(self) -> float:
        """The lowest airspeed the autopilot will hold: stall + margin."""
        return self.stall_speed_mps + self.stall_margin_mps

    def min_turn_radius_m(self, airspeed_mps: float | None = None) -> float:
        v = self.cruise_airspeed_mps if airspeed_mps is None else airspeed_mps
        return v * v / (self.turn_efficiency * G * math.tan(math.radians(self.max_bank_deg)))


@dataclass
class AircraftState:
    """Mutable state of the simulated aircraft (SI, ENU, radians)."""

    t: float
    position: NDArray[np.float64]
    heading_rad: float
    airspeed_mps: float
    vrate_mps: float = 0.0
    bank_rad: float = 0.0

    def air_velocity(self) -> NDArray[np.float64]:
        horizontal = math.sqrt(max(self.airspeed_mps**2 - self.vrate_mps**2, 0.0))
        return np.array([horizontal * math.sin(self.heading_rad), horizontal * math.cos(self.heading_rad),
                         self.vrate_mps])


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Aircraft:
    """Integrates `AircraftState` under heading / vertical-rate / airspeed targets."""

    def __init__(self, params: AircraftParams, state: AircraftState) -> None:
        self.params = params
        self.state = state
        self._bank_max = math.radians(params.max_bank_deg)
        self._roll_rate_max = math.radians(params.max_roll_rate_dps)
        self._turn_sign = 0.0  # committed direction of a large turn (see `_heading_error`)
        self._limits = np.array([params.heading_gain_per_s, self._bank_max, self._roll_rate_max,
                                 params.bank_time_constant_s, params.vrate_limit_mps, params.vrate_time_constant_s,
                                 params.min_airspeed_mps, params.max_speed_mps, params.airspeed_time_constant_s,
                                 math.radians(90.0), math.radians(120.0), params.turn_efficiency])

    def _heading_error(self, target_rad: float) -> float:
        """Heading error, with the turn direction committed once a turn of more
        than 120° has begun: a reference close to behind the aircraft would
        otherwise flip between left and right as it moves by a degree, and the
        aircraft would fly straight on, dithering."""
        error = wrap_pi(target_rad - self.state.heading_rad)
        if abs(error) < math.radians(90.0):
            self._turn_sign = 0.0
        elif abs(error) > math.radians(120.0):
            if self._turn_sign == 0.0:
                self._turn_sign = math.copysign(1.0, error)
            elif math.copysign(1.0, error) != self._turn_sign:
                error += self._turn_sign * 2.0 * math.pi
        return error

    def step(
        self,
        dt: float,
        heading_rad: float,
        vrate_mps: float,
        airspeed_mps: float,
        wind_mps: NDArray[np.float64],
        gust_along_mps: float = 0.0,
    ) -> None:
        """Advance by ``dt`` towards the targets, in wind ``wind_mps`` (ENU,
        mean + turbulence); ``gust_along_mps`` is the gust along the flight path
        (a tailwind gust lowers the indicated airspeed)."""
        p, s = self.params, self.state
        v = max(s.airspeed_mps, 1.0)
        error = self._heading_error(heading_rad)
        bank_cmd = max(-self._bank_max, min(self._bank_max, math.atan(p.heading_gain_per_s * error * v / G)))
        bank_rate = (bank_cmd - s.bank_rad) / p.bank_time_constant_s
        bank_rate = max(-self._roll_rate_max, min(self._roll_rate_max, bank_rate))
        s.bank_rad += bank_rate * dt
        s.heading_rad = (s.heading_rad + p.turn_efficiency * G * math.tan(s.bank_rad) / v * dt) % (2.0 * math.pi)
        target_vrate = max(-p.vrate_limit_mps, min(p.vrate_limit_mps, vrate_mps))
        s.vrate_mps += (target_vrate - s.vrate_mps) * (1.0 - math.exp(-dt / p.vrate_time_constant_s))
        target_speed = max(p.min_airspeed_mps, min(p.max_speed_mps, airspeed_mps))
        indicated = s.airspeed_mps - gust_along_mps
        s.airspeed_mps += (target_speed - indicated) * (1.0 - math.exp(-dt / p.airspeed_time_constant_s))
        s.position = s.position + (s.air_velocity() + wind_mps) * dt
        s.t += dt

    def step_compiled(self, dt: float, heading_rad: float, vrate_mps: float, airspeed_mps: float,
                      wind_mps: NDArray[np.float64], gust_mps: NDArray[np.float64], gust_heading_rad: float) -> float:
        """`step` compiled (`sim_vehicle._dynamics_numba.aircraft_step`), for the
        simulator's 50 Hz loop: in mean wind ``wind_mps`` (ENU) plus the gust
        ``gust_mps`` (u along the path, v right, w up) as seen at heading
        ``gust_heading_rad``. Same arithmetic as `step` with ``wind_mps`` + the
        rotated gust and ``gust_along_mps`` = u. Returns the distance flown."""
        s = self.state
        (s.position, s.heading_rad, s.airspeed_mps, s.vrate_mps, s.bank_rad, self._turn_sign,
         flown) = aircraft_step(dt, heading_rad, vrate_mps, airspeed_mps, wind_mps, gust_mps, gust_heading_rad,
                                s.position, s.heading_rad, s.airspeed_mps, s.vrate_mps, s.bank_rad, self._turn_sign,
                                self._limits)
        s.t += dt
        return flown

    def indicated_airspeed(self, gust_along_mps: float = 0.0) -> float:
        return self.state.airspeed_mps - gust_along_mps
