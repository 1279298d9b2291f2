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


def fly(scenario: Scenario, seed: int | None = None, progress: Callable[[float], None] | None = None,
        stop_on_collision: bool = True) -> FlightResult:
    """Fly ``scenario`` and return the log and summary. ``progress`` gets the
    simulated time now and then.

    The flight ends at the first contact with a true (unexpanded) obstacle,
    checked at every dynamics step (50 Hz): outcome ``collision``, and the
    goal is not reached (a last log row is written at the point of contact).
    `panelnav eval` and `panelnav fly` share this one behaviour;
    ``stop_on_collision=False`` flies on through the box, for analysis only
    (the outcome is still ``collision``)."""
    seed = scenario.seed if seed is None else seed
    ap = scenario.aircraft_params
    assert ap is not None, "load scenarios with panelnav.scenario.load_scenario"
    vehicle = simulated_vehicle(scenario, seed)
    state = vehicle.state
    vrate_limit = min(scenario.planner.vrate_limit_mps, ap.vrate_limit_mps)
    planner = AvoidancePlanner(scenario.goals, scenario.planner.field_params(), scenario.map, scenario.mission,
                               airspeed_mps=scenario.start.airspeed_mps, vrate_limit_mps=vrate_limit)
    relay = Relay(Limits(vrate_limit, ap.min_airspeed_mps, ap.max_speed_mps))
    monitor = FlightMonitor(scenario.boxes())
    result = FlightResult(scenario)

    scan_every = max(1, round(1.0 / (scenario.sensor.rate_hz * DT_S)))
    guide_every = max(1, round(1.0 / (scenario.mission.guidance_rate_hz * DT_S)))
    n_steps = math.ceil(scenario.time_limit_s / DT_S)
    saturated_s, last_hits, reached = 0.0, 0, False
    last_boxes: list[Box] | None = None
    monitor.sample(state.position, vehicle.indicated_airspeed(), state.vrate_mps)
    for k in range(n_steps + 1):
        t = state.t
        pos = state.position
        if k % scan_every == 0:
            scan = vehicle.scan()
            last_hits = scan.count
            planner.on_scan(scan)
        if k % guide_every == 0:
            ground_velocity = vehicle.ground_velocity()
            g = planner.guidance(t, pos, ground_velocity, aircraft=Snapshot(
                pos.copy(), state.heading_rad, state.bank_rad, state.airspeed_mps, state.vrate_mps, ground_velocity))
            for ev in [*planner.pop_events(), *([g.event] if g.event is not None else [])]:
                result.events.append({"t_s": round(t, 3), "kind": ev.kind, "level": ev.level,
                                      "manoeuvre": ev.manoeuvre, "detail": ev.detail})
            reached = g.complete
            out = relay.from_planner(g.heading_rad, g.vrate_mps, g.airspeed_mps)
            if out is not None:
                vehicle.submit(Command(out.heading_rad, out.vrate_mps, out.airspeed_mps))
            cmd = vehicle.autopilot.command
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
                g.known_boxes, g.goal_index, monitor.clearance(pos), vehicle.autopilot.mode.value, g.manoeuvre,
            ))
            if progress is not None and k % (guide_every * 50) == 0:
                progress(t)
            if reached:
                break
        vehicle.step()
        d = monitor.sample(state.position, vehicle.indicated_airspeed(), state.vrate_mps)
        if stop_on_collision and d == 0.0:
            pos, cmd = state.position, vehicle.autopilot.command
            result.rows.append((
                round(state.t, 3), pos[0], pos[1], pos[2], math.degrees(state.heading_rad), state.airspeed_mps,
                state.vrate_mps, math.degrees(state.bank_rad), math.degrees(g.heading_rad), g.vrate_mps,
                g.airspeed_mps, math.degrees(cmd.heading_rad), cmd.vrate_mps, cmd.airspeed_mps, last_hits,
                g.known_boxes, g.goal_index, d, vehicle.autopilot.mode.value, g.manoeuvre,
            ))
            break

    result.summary = flight_summary(scenario, seed, reached, state.t, monitor, saturated_s) | {
        "field_solves": planner.solves,
        "field_solve_failures": planner.solve_failures,
        "field_adaptations": planner.field_adaptations,
        "commands_rejected": vehicle.autopilot.rejected,
        "commands_dropped_by_relay": relay.dropped,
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
    }}


def simulated_vehicle(scenario: Scenario, seed: int) -> SimulatedVehicle:
    """The scenario's aircraft at its start state, among its true obstacles."""
    assert scenario.aircraft_params is not None
    return SimulatedVehicle(
        scenario.aircraft_params, scenario.start.position_m, math.radians(scenario.start.heading_deg),
        scenario.start.airspeed_mps, scenario.boxes(), scenario.sensor, scenario.wind.mean_mps,
        scenario.turbulence.w20_mps, seed,
    )


def flight_summary(scenario: Scenario, seed: int, reached: bool, time_s: float, monitor: FlightMonitor,
                   vrate_saturated_s: float) -> dict[str, Any]:
    """The summary keys every flight reports (fly and up alike)."""
    assert scenario.aircraft_params is not None
    return {
        "scenario": scenario.name,
        "seed": seed,
        "outcome": flight_outcome(reached, monitor.collisions, monitor.min_airspeed,
                                  scenario.aircraft_params.stall_speed_mps),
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


def flight_outcome(reached: bool, collisions: int, min_airspeed_mps: float, stall_speed_mps: float) -> str:
    """One word for how a flight ended, worst first: ``collision`` (any contact
    with a true obstacle, whatever came after), ``stall`` (indicated airspeed
    below stall), ``reached`` (every goal), else ``timeout``."""
    if collisions:
        return "collision"
    if min_airspeed_mps < stall_speed_mps:
        return "stall"
    return "reached" if reached else "timeout"


def _box_dict(b: Box) -> dict[str, Any]:
    return {"center": [round(b.center[0], 2), round(b.center[1], 2)], "size": [round(b.size[0], 2),
            round(b.size[1], 2)], "height": round(b.height, 2), "yaw_deg": round(b.yaw_deg, 2)}
