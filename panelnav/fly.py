"""`panelnav fly`: the whole chain in one process, deterministically.

Aircraft + autopilot emulator + turbulence + range finder (sim_vehicle), the
avoidance planner (planner) and the ground station's state machine
(ground_station, the one `panelnav gs` runs), stepped on one clock as fast
as the machine allows. The same seed gives the same flight.

Clock: dynamics at 50 Hz; scans at the sensor rate and guidance at the
mission's guidance rate (10 Hz by default), both on that clock.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground_station.station import Limits, Station
from panelnav.scenario import Scenario
from planner import Box
from planner.mission import AvoidancePlanner
from planner.safety import Snapshot
from sim_vehicle.autopilot import Command
from sim_vehicle.simulation import DT_S, FlightMonitor, SimulatedVehicle

LOG_COLUMNS = (
    "t_s", "east_m", "north_m", "up_m", "heading_deg", "airspeed_mps", "vrate_mps", "bank_deg",
    "ref_heading_deg", "ref_vrate_mps", "ref_airspeed_mps", "cmd_heading_deg", "cmd_vrate_mps",
    "cmd_airspeed_mps", "scan_hits", "known_boxes", "goal_index", "clearance_m", "autopilot_mode", "safety",
)


@dataclass
class FlightResult:
    """Everything a flight leaves: the log rows, the known-box history, the summary."""

    scenario: Scenario
    rows: list[tuple] = field(default_factory=list)
    box_history: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """One log column; NaN where a row is shorter (a writer that does not
        fill the newer columns), text columns as an object array."""
        index = LOG_COLUMNS.index(name)
        values = [row[index] if index < len(row) else math.nan for row in self.rows]
        try:
            return np.array(values, dtype=float)
        except ValueError:
            return np.array(values, dtype=object)


class FlightLog:
    """The one flight-log builder, `fly`'s and `up`'s: a row of `LOG_COLUMNS`
    per guidance step, the time the reference's vertical rate sat at the
    limit, and the known boxes each time they change."""

    def __init__(self, result: FlightResult, vrate_limit_mps: float, step_s: float) -> None:
        self.result = result
        self.vrate_limit_mps = vrate_limit_mps
        self.step_s = step_s
        self.vrate_saturated_s = 0.0
        self._last_boxes: list[Box] | None = None

    def row(self, t: float, position: Any, heading_rad: float, airspeed_mps: float, vrate_mps: float,
            bank_rad: float, ref: tuple[float, float, float], cmd: tuple[float, float, float], scan_hits: int,
            known_boxes: int, goal_index: int, clearance_m: float, autopilot_mode: str, safety: str = "",
            count: bool = True) -> None:
        """One step: the aircraft, the reference ``ref`` and the command ``cmd``
        (each heading rad, vertical rate, airspeed), the newest scan's hits, and
        the safety monitor's manoeuvre (empty while the field flies). ``count``
        False: a row that is not a guidance step (the point of contact)."""
        if count and abs(ref[1]) >= self.vrate_limit_mps - 1e-9:
            self.vrate_saturated_s += self.step_s
        self.result.rows.append((
            round(t, 3), position[0], position[1], position[2], math.degrees(heading_rad), airspeed_mps, vrate_mps,
            math.degrees(bank_rad), math.degrees(ref[0]), ref[1], ref[2], math.degrees(cmd[0]), cmd[1], cmd[2],
            scan_hits, known_boxes, goal_index, clearance_m, autopilot_mode, safety,
        ))

    def boxes(self, t: float, boxes: list[Box]) -> None:
        if boxes != self._last_boxes:
            self.result.box_history.append({"t_s": round(t, 3), "boxes": list(boxes)})
            self._last_boxes = boxes


def guidance_step_s(scenario: Scenario) -> float:
    """The log's step: the mission's guidance period on the dynamics clock."""
    return max(1, round(1.0 / (scenario.mission.guidance_rate_hz * DT_S))) * DT_S


def fly(scenario: Scenario, seed: int | None = None, progress: Callable[[float], None] | None = None,
        stop_on_collision: bool = True, stop: threading.Event | None = None) -> FlightResult:
    """Fly ``scenario`` and return the log and summary. ``progress`` gets the
    simulated time now and then.

    The flight ends at the first contact with a true (unexpanded) obstacle,
    checked at every dynamics step (50 Hz): outcome ``collision``, and the
    goal is not reached (a last log row is written at the point of contact).
    `panelnav eval` and `panelnav fly` share this one behaviour;
    ``stop_on_collision=False`` flies on through the box, for analysis only
    (the outcome is still ``collision``). ``stop`` set (a stop signal) ends
    the flight at the next guidance step: outcome ``interrupted``, the log
    and summary as far as it flew."""
    seed = scenario.seed if seed is None else seed
    ap = scenario.aircraft_params
    assert ap is not None, "load scenarios with panelnav.scenario.load_scenario"
    vehicle = simulated_vehicle(scenario, seed)
    state = vehicle.state
    planner = avoidance_planner(scenario)
    station = Station(station_limits(scenario), scenario.gs, scenario.start.airspeed_mps)
    monitor = FlightMonitor(scenario.boxes())
    result = FlightResult(scenario)
    log = FlightLog(result, scenario.vrate_limit_mps(), guidance_step_s(scenario))

    scan_every = max(1, round(1.0 / (scenario.sensor.rate_hz * DT_S)))
    guide_every = max(1, round(1.0 / (scenario.mission.guidance_rate_hz * DT_S)))
    n_steps = math.ceil(scenario.time_limit_s / DT_S)
    last_hits, reached, interrupted = 0, False, False
    monitor.sample(state.position, vehicle.indicated_airspeed(), state.vrate_mps)
    for k in range(n_steps + 1):
        t = state.t
        pos = state.position
        if k % scan_every == 0:
            scan = vehicle.scan()
            last_hits = scan.count
            planner.on_scan(scan)
        if k % guide_every == 0:
            if stop is not None and stop.is_set():
                interrupted = True
                break
            ground_velocity = vehicle.ground_velocity()
            g = planner.guidance(t, pos, ground_velocity, aircraft=Snapshot(
                pos.copy(), state.heading_rad, state.bank_rad, state.airspeed_mps, state.vrate_mps, ground_velocity))
            for ev in [*planner.pop_events(), *([g.event] if g.event is not None else [])]:
                result.events.append({"t_s": round(t, 3), "kind": ev.kind, "level": ev.level,
                                      "manoeuvre": ev.manoeuvre, "detail": ev.detail})
            reached = g.complete
            station.observe(t, state.heading_rad)
            out = station.on_guidance(t, g.heading_rad, g.vrate_mps, g.airspeed_mps).command
            if out is not None:
                vehicle.submit(Command(out.heading_rad, out.vrate_mps, out.airspeed_mps))
            cmd = vehicle.autopilot.command
            log.boxes(t, planner.known_boxes)
            log.row(t, pos, state.heading_rad, state.airspeed_mps, state.vrate_mps, state.bank_rad,
                    (g.heading_rad, g.vrate_mps, g.airspeed_mps), (cmd.heading_rad, cmd.vrate_mps, cmd.airspeed_mps),
                    last_hits, g.known_boxes, g.goal_index, monitor.clearance(pos), vehicle.autopilot.mode.value,
                    g.manoeuvre)
            if progress is not None and k % (guide_every * 50) == 0:
                progress(t)
            if reached:
                break
        vehicle.step()
        d = monitor.sample(state.position, vehicle.indicated_airspeed(), state.vrate_mps)
        if stop_on_collision and d == 0.0:  # the point of contact is the log's last row
            pos, cmd = state.position, vehicle.autopilot.command
            log.row(state.t, pos, state.heading_rad, state.airspeed_mps, state.vrate_mps, state.bank_rad,
                    (g.heading_rad, g.vrate_mps, g.airspeed_mps), (cmd.heading_rad, cmd.vrate_mps, cmd.airspeed_mps),
                    last_hits, g.known_boxes, g.goal_index, d, vehicle.autopilot.mode.value, g.manoeuvre,
                    count=False)
            break

    result.summary = flight_summary(scenario, seed, reached, state.t, monitor, log.vrate_saturated_s,
                                    interrupted) | {
        "field_solves": planner.solves,
        "field_solve_failures": planner.solve_failures,
        "field_adaptations": planner.field_adaptations,
        "commands_rejected": vehicle.autopilot.rejected,
        "commands_dropped_by_relay": station.dropped,
        "final_position_m": [round(float(v), 2) for v in state.position],
    } | safety_summary(planner, guide_every * DT_S)
    return result


def safety_summary(planner: AvoidancePlanner, step_s: float) -> dict[str, Any]:
    """What the safety monitor did in a flight (summary.json's ``safety`` key)."""
    c = planner.safety.counters
    return {"safety": {
        "enabled": planner.safety.params.enabled,
        "emergencies": c.emergencies,
        "escape_switches": c.switches,
        "escape_s": round(sum(c.escape_steps.values()) * step_s, 2),
        "escape_s_by_manoeuvre": {k: round(v * step_s, 2) for k, v in sorted(c.escape_steps.items())},
        "no_clear_escape_steps": c.no_clear_escape,
        "turn_ratio_seen": round(c.turn_ratio, 3),
        "turn_factor": planner.safety.predictor.turn_factor,
    }}


def simulated_vehicle(scenario: Scenario, seed: int) -> SimulatedVehicle:
    """The scenario's aircraft at its start state, among its true obstacles."""
    assert scenario.aircraft_params is not None
    return SimulatedVehicle(
        scenario.aircraft_params, scenario.start.position_m, math.radians(scenario.start.heading_deg),
        scenario.start.airspeed_mps, scenario.boxes(), scenario.sensor, scenario.wind.mean_mps,
        scenario.turbulence.w20_mps, seed, scenario.vehicle.lost_link_s,
    )


def avoidance_planner(scenario: Scenario) -> AvoidancePlanner:
    """The scenario's planner (`fly`'s, and `panelnav planner`'s)."""
    return AvoidancePlanner(scenario.goals, scenario.planner.field_params(), scenario.map, scenario.mission,
                            airspeed_mps=scenario.start.airspeed_mps, vrate_limit_mps=scenario.vrate_limit_mps(),
                            start=(scenario.start.position_m, math.radians(scenario.start.heading_deg)))


def station_limits(scenario: Scenario) -> Limits:
    """What the ground station lets through for the scenario's aircraft (`fly`'s and `panelnav gs`'s)."""
    ap = scenario.aircraft_params
    assert ap is not None
    return Limits(scenario.vrate_limit_mps(), ap.min_airspeed_mps, ap.max_speed_mps)


def flight_summary(scenario: Scenario, seed: int, reached: bool, time_s: float, monitor: FlightMonitor,
                   vrate_saturated_s: float, interrupted: bool = False) -> dict[str, Any]:
    """The summary keys every flight reports (fly and up alike)."""
    assert scenario.aircraft_params is not None
    return {
        "scenario": scenario.name,
        "seed": seed,
        "outcome": flight_outcome(reached, monitor.collisions, monitor.min_airspeed,
                                  scenario.aircraft_params.stall_speed_mps, interrupted),
        "reached_goal": reached and not monitor.collisions,
        "time_s": round(time_s, 3),
        "path_length_m": round(monitor.path_m, 2),
        "min_clearance_m": None if math.isinf(monitor.min_clearance) else round(monitor.min_clearance, 3),
        "min_airspeed_mps": round(float(monitor.min_airspeed), 3),
        "max_abs_vrate_mps": round(float(monitor.max_abs_vrate), 3),
        "collisions": monitor.collisions,
        "vrate_saturated_s": round(vrate_saturated_s, 2),
        "stall_speed_mps": scenario.aircraft_params.stall_speed_mps,
    }


def flight_outcome(reached: bool, collisions: int, min_airspeed_mps: float, stall_speed_mps: float,
                   interrupted: bool = False) -> str:
    """One word for how a flight ended, worst first: ``collision`` (any contact
    with a true obstacle, whatever came after), ``stall`` (indicated airspeed
    below stall), ``reached`` (every goal), ``interrupted`` (stopped by a
    signal before the goal or the time limit), else ``timeout``."""
    if collisions:
        return "collision"
    if min_airspeed_mps < stall_speed_mps:
        return "stall"
    if reached:
        return "reached"
    return "interrupted" if interrupted else "timeout"



