"""The simulated vehicle on one clock: aircraft + autopilot emulator +
turbulence + range finder (what the paper's Cloud Cap simulator and Piccolo
were), and a monitor that measures the flight against the true obstacles.

Both `panelnav fly` (one process) and `panelnav vehicle` (a process on the
bus) drive this same object, so the two cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from bridge.scan import Scan
from planner import Box
from sim_vehicle._dynamics_numba import true_clearance
from sim_vehicle.aircraft import Aircraft, AircraftParams, AircraftState
from sim_vehicle.autopilot import AutopilotEmulator, Command, CommandResult
from sim_vehicle.range_finder import RangeFinder, SensorParams
from sim_vehicle.turbulence import DrydenTurbulence

DT_S = 0.02  # dynamics step (50 Hz)
GUST_EVERY = 5  # turbulence sampled at 10 Hz (exact discretisation) and held in between


class VehicleParams(Params, frozen=True):
    """The ``vehicle`` section of a scenario: the simulated autopilot's safety timing."""

    lost_link_s: Annotated[float, msgspec.Meta(
        gt=0.0, le=60.0, description="no command for this long → loiter (vehicle time; also the MAVLink "
                                     "bridge's command_timeout_s, and the face's GCS timeout in wall time)")] = 3.0


class SimulatedVehicle:
    def __init__(
        self,
        aircraft: AircraftParams,
        position_m: Sequence[float],
        heading_rad: float,
        airspeed_mps: float,
        boxes: Sequence[Box],
        sensor: SensorParams,
        wind_mps: Sequence[float] = (0.0, 0.0, 0.0),
        w20_mps: float = 0.0,
        seed: int = 0,
        lost_link_s: float = 3.0,
    ) -> None:
        self.params = aircraft
        self.state = AircraftState(0.0, np.array(position_m, dtype=float), heading_rad, airspeed_mps)
        self.aircraft = Aircraft(aircraft, self.state)
        self.autopilot = AutopilotEmulator(aircraft, Command(heading_rad, 0.0, airspeed_mps), lost_link_s)
        self.sensor = RangeFinder(sensor, boxes, seed=seed)
        self.turbulence = DrydenTurbulence(w20_mps, seed=seed + 1)
        self.wind = np.array(wind_mps, dtype=float)
        self.gust = np.zeros(3)
        self.steps = 0

    @property
    def t(self) -> float:
        return self.state.t

    def submit(self, command: Command) -> CommandResult:
        return self.autopilot.submit(command, self.state.t)

    def scan(self) -> Scan:
        return self.sensor.scan(self.state.t, self.state.position, self.state.heading_rad)

    def ground_velocity(self) -> NDArray[np.float64]:
        return self.state.air_velocity() + self.wind + self._gust_enu()

    def indicated_airspeed(self) -> float:
        return self.aircraft.indicated_airspeed(float(self.gust[0]))

    def _gust_enu(self) -> NDArray[np.float64]:
        s, c = math.sin(self.state.heading_rad), math.cos(self.state.heading_rad)
        g = self.gust
        return np.array([g[0] * s + g[1] * c, g[0] * c - g[1] * s, g[2]])

    def step(self) -> float:
        """Advance one `DT_S`; returns the distance flown."""
        st = self.state
        targets = self.autopilot.targets(st)
        if self.steps % GUST_EVERY == 0:
            self.gust = self.turbulence.step(DT_S * GUST_EVERY, st.position[2], st.airspeed_mps)
        flown = self.aircraft.step_compiled(DT_S, targets.heading_rad, targets.vrate_mps, targets.airspeed_mps,
                                            self.wind, self.gust, st.heading_rad)
        self.steps += 1
        return flown


class Clearance:
    """Distance from a point to the nearest true (unexpanded) box, vectorised over boxes."""

    def __init__(self, boxes: Sequence[Box]) -> None:
        self.n = len(boxes)
        self.centre = np.array([[b.center[0], b.center[1], b.height / 2] for b in boxes]).reshape(-1, 3)
        yaw = np.radians([b.yaw_deg for b in boxes])
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)
        self.half = np.array([[b.size[0] / 2, b.size[1] / 2, b.height / 2] for b in boxes]).reshape(-1, 3)

    def __call__(self, p: NDArray[np.float64]) -> float:
        """Compiled (`sim_vehicle._dynamics_numba.true_clearance`): the flight
        measures it at every 50 Hz step; `numpy` is the same formula vectorised."""
        if not self.n:
            return math.inf
        return true_clearance(p, self.centre, self.cos, self.sin, self.half)

    def numpy(self, p: NDArray[np.float64]) -> float:
        """`__call__` in numpy (the reference for the compiled one)."""
        if not self.n:
            return math.inf
        de, dn, du = p[0] - self.centre[:, 0], p[1] - self.centre[:, 1], p[2] - self.centre[:, 2]
        qx = np.maximum(np.abs(self.cos * de + self.sin * dn) - self.half[:, 0], 0.0)
        qy = np.maximum(np.abs(self.cos * dn - self.sin * de) - self.half[:, 1], 0.0)
        qz = np.maximum(np.abs(du) - self.half[:, 2], 0.0)
        return float(np.sqrt(qx * qx + qy * qy + qz * qz).min())


class FlightMonitor:
    """Measures a flight against the true obstacles, one sample at a time."""

    def __init__(self, boxes: Sequence[Box]) -> None:
        self.clearance = Clearance(boxes)
        self.min_clearance = math.inf
        self.collisions = 0
        self.path_m = 0.0
        self.min_airspeed = math.inf
        self.max_abs_vrate = 0.0
        self._inside = False
        self._last: tuple[float, float, float] | None = None

    def sample(self, position: NDArray[np.float64], airspeed_mps: float, vrate_mps: float) -> float:
        """Record one sample; returns its clearance. (Scalar arithmetic: it runs at
        every 50 Hz step, and three floats cost less than two small arrays.)"""
        x, y, z = float(position[0]), float(position[1]), float(position[2])
        if self._last is not None:
            dx, dy, dz = x - self._last[0], y - self._last[1], z - self._last[2]
            self.path_m += math.sqrt(dx * dx + dy * dy + dz * dz)
        self._last = (x, y, z)
        d = self.clearance(position)
        self.min_clearance = min(self.min_clearance, d)
        if d == 0.0 and not self._inside:
            self.collisions += 1
        self._inside = d == 0.0
        self.min_airspeed = min(self.min_airspeed, airspeed_mps)
        self.max_abs_vrate = max(self.max_abs_vrate, abs(vrate_mps))
        return d
