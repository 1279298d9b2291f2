"""`panelnav fly`: the whole chain in one process, deterministically.

Aircraft + autopilot emulator + turbulence + range finder (sim_vehicle), the
avoidance planner (planner) and the ground station's relay logic in AUTO
(ground_station), stepped on one clock as fast as the machine allows. The
same seed gives the same flight.

Clock: dynamics at 50 Hz; scans at the sensor rate and guidance at the
mission's guidance rate (10 Hz by default), both on that clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground_station.relay import Limits, Relay
from panelnav.scenario import Scenario
from planner import Box
from planner.mission import AvoidancePlanner
from sim_vehicle.aircraft import Aircraft, AircraftState
from sim_vehicle.autopilot import AutopilotEmulator, Command
from sim_vehicle.range_finder import RangeFinder
from sim_vehicle.turbulence import DrydenTurbulence

DT_S = 0.02
GUST_EVERY = 5  # turbulence sampled at 10 Hz (exact discretisation) and held in between

LOG_COLUMNS = (
    "t_s", "east_m", "north_m", "up_m", "heading_deg", "airspeed_mps", "vrate_mps", "bank_deg",
    "ref_heading_deg", "ref_vrate_mps", "ref_airspeed_mps", "cmd_heading_deg", "cmd_vrate_mps",
    "cmd_airspeed_mps", "scan_hits", "known_boxes", "goal_index", "clearance_m", "autopilot_mode",
)


@dataclass
class FlightResult:
    """Everything a flight leaves: the log rows, the known-box history, the summary."""

    scenario: Scenario
    rows: list[tuple] = field(default_factory=list)
    box_history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        index = LOG_COLUMNS.index(name)
        return np.array([row[index] for row in self.rows], dtype=float)


class _Clearance:
    """Distance from a point to the nearest true (unexpanded) box, vectorised over boxes."""

    def __init__(self, boxes: list[Box]) -> None:
        self.n = len(boxes)
        if self.n:
            self.centre = np.array([[b.center[0], b.center[1], b.height / 2] for b in boxes])
            yaw = np.radians([b.yaw_deg for b in boxes])
            self.cos, self.sin = np.cos(yaw), np.sin(yaw)
            self.half = np.array([[b.size[0] / 2, b.size[1] / 2, b.height / 2] for b in boxes])

    def __call__(self, p: np.ndarray) -> float:
        if not self.n:
            return math.inf
        de, dn, du = p[0] - self.centre[:, 0], p[1] - self.centre[:, 1], p[2] - self.centre[:, 2]
        qx = np.maximum(np.abs(self.cos * de + self.sin * dn) - self.half[:, 0], 0.0)
        qy = np.maximum(np.abs(self.cos * dn - self.sin * de) - self.half[:, 1], 0.0)
        qz = np.maximum(np.abs(du) - self.half[:, 2], 0.0)
        return float(np.sqrt(qx * qx + qy * qy + qz * qz).min())


def fly(scenario: Scenario, seed: int | None = None, progress: Callable[[float], None] | None = None) -> FlightResult:
    """Fly ``scenario`` and return the log and summary. ``progress`` gets the
    simulated time now and then."""
    seed = scenario.seed if seed is None else seed
    ap = scenario.aircraft_params
    assert ap is not None, "load scenarios with panelnav.scenario.load_scenario"
    true_boxes = scenario.boxes()
    start = np.array(scenario.start.position_m, dtype=float)
    state = AircraftState(0.0, start.copy(), math.radians(scenario.start.heading_deg), scenario.start.airspeed_mps)
    aircraft = Aircraft(ap, state)
    autopilot = AutopilotEmulator(ap, Command(state.heading_rad, 0.0, scenario.start.airspeed_mps))
    sensor = RangeFinder(scenario.sensor, true_boxes, seed=seed)
    turbulence = DrydenTurbulence(scenario.turbulence.w20_mps, seed=seed + 1)
    vrate_limit = min(scenario.planner.vrate_limit_mps, ap.vrate_limit_mps)
    planner = AvoidancePlanner(scenario.goals, scenario.planner.field_params(), scenario.map, scenario.mission,
                               airspeed_mps=scenario.start.airspeed_mps, vrate_limit_mps=vrate_limit)
    relay = Relay(Limits(vrate_limit, ap.min_airspeed_mps, ap.max_speed_mps))
    clearance = _Clearance(true_boxes)
    wind = np.array(scenario.wind.mean_mps, dtype=float)
    result = FlightResult(scenario)

    scan_every = max(1, round(1.0 / (scenario.sensor.rate_hz * DT_S)))
    guide_every = max(1, round(1.0 / (scenario.mission.guidance_rate_hz * DT_S)))
    n_steps = math.ceil(scenario.time_limit_s / DT_S)
    min_clear, min_airspeed, max_vrate, saturated_s = math.inf, math.inf, 0.0, 0.0
    collisions, inside, path, last_hits = 0, False, 0.0, 0
    reached = False
    last_boxes: list[Box] | None = None
    cmd = autopilot.command
    for k in range(n_steps + 1):
        t = k * DT_S
        pos = state.position
        if k % scan_every == 0:
            scan = sensor.scan(t, pos, state.heading_rad)
            last_hits = scan.count
            planner.on_scan(scan)
        if k % guide_every == 0:
            g = planner.guidance(t, pos, state.air_velocity() + wind)
            if g.complete:
                reached = True
            out = relay.from_planner(g.heading_rad, g.vrate_mps, g.airspeed_mps)
            if out is not None:
                autopilot.submit(Command(out.heading_rad, out.vrate_mps, out.airspeed_mps), t)
            cmd = autopilot.command
            if abs(g.vrate_mps) >= vrate_limit - 1e-9:
                saturated_s += guide_every * DT_S
            boxes = planner.known_boxes
            if boxes != last_boxes:
                result.box_history.append({"t_s": round(t, 3), "boxes": [_box_dict(b) for b in boxes]})
                last_boxes = boxes
            result.rows.append((
                round(t, 3), pos[0], pos[1], pos[2], math.degrees(state.heading_rad), state.airspeed_mps,
                state.vrate_mps, math.degrees(state.bank_rad), math.degrees(g.heading_rad), g.vrate_mps,
                g.airspeed_mps, math.degrees(cmd.heading_rad), cmd.vrate_mps, cmd.airspeed_mps, last_hits,
                g.known_boxes, g.goal_index, clearance(pos), autopilot.mode.value,
            ))
            if progress is not None and k % (guide_every * 50) == 0:
                progress(t)
            if reached:
                break
        targets = autopilot.targets(state)
        if k % GUST_EVERY == 0:
            gust = turbulence.step(DT_S * GUST_EVERY, pos[2], state.airspeed_mps)
        s, c = math.sin(state.heading_rad), math.cos(state.heading_rad)
        gust_enu = np.array([gust[0] * s + gust[1] * c, gust[0] * c - gust[1] * s, gust[2]])
        before = pos.copy()
        aircraft.step(DT_S, targets.heading_rad, targets.vrate_mps, targets.airspeed_mps, wind + gust_enu,
                      gust_along_mps=gust[0])
        path += float(np.linalg.norm(state.position - before))
        d = clearance(state.position)
        min_clear = min(min_clear, d)
        if d == 0.0 and not inside:
            collisions += 1
        inside = d == 0.0
        min_airspeed = min(min_airspeed, aircraft.indicated_airspeed(gust[0]))
        max_vrate = max(max_vrate, abs(state.vrate_mps))

    result.summary = {
        "scenario": scenario.name,
        "seed": seed,
        "reached_goal": reached,
        "time_s": round(state.t, 3),
        "path_length_m": round(path, 2),
        "min_clearance_m": None if math.isinf(min_clear) else round(min_clear, 3),
        "min_airspeed_mps": round(min_airspeed, 3),
        "max_abs_vrate_mps": round(max_vrate, 3),
        "collisions": collisions,
        "vrate_saturated_s": round(saturated_s, 2),
        "stall_speed_mps": ap.stall_speed_mps,
        "field_solves": planner.solves,
        "field_solve_failures": planner.solve_failures,
        "commands_rejected": autopilot.rejected,
        "commands_dropped_by_relay": relay.dropped,
        "final_position_m": [round(float(v), 2) for v in state.position],
    }
    return result


def _box_dict(b: Box) -> dict[str, Any]:
    return {"center": [round(b.center[0], 2), round(b.center[1], 2)], "size": [round(b.size[0], 2),
            round(b.size[1], 2)], "height": round(b.height, 2), "yaw_deg": round(b.yaw_deg, 2)}
