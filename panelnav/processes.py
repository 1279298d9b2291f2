"""The chain's processes, each built from a scenario: `panelnav vehicle`,
`bridge`, `sensor`, `planner` and `gs` are thin shells over these."""

from __future__ import annotations

import dataclasses
import logging
import math

from bridge.bus import BusConfig
from panelnav.bus_roles import bus_for
from panelnav.errors import UserError
from panelnav.scenario import Scenario, load_scenario

__all__ = ["LOCKSTEP_START_S", "run_bridge", "run_gs", "run_planner", "run_sensor", "run_vehicle",
           "run_vehicle_mavlink"]

log = logging.getLogger(__name__)

LOCKSTEP_START_S = 120.0
"""In lockstep the vehicle waits this long (wall time) for the planner's first
answer before it flies anyway: a planner on a cold kernel cache compiles first."""


def scenario_bus(sc: Scenario | None, bus: BusConfig | None, role: str, port: int) -> BusConfig:
    """How ``role`` joins the bus (``bus``, else the embedded default), with
    the scenario's ``bus`` section (its liveliness lease) applied."""
    bus = bus or bus_for(role, port)
    return bus if sc is None else dataclasses.replace(bus, lease_ms=round(sc.bus.lease_s * 1000.0))


def run_vehicle(scenario_path: str, vehicle: str, port: int, speedup: float, seed: int | None,
                bus: BusConfig | None = None, lockstep: bool = False, time_limit_s: float | None = None) -> int:
    from panelnav.fly import simulated_vehicle
    from sim_vehicle.service import VehicleService

    sc = load_scenario(scenario_path)
    sim = simulated_vehicle(sc, sc.seed if seed is None else seed)
    service = VehicleService(sim, scenario_bus(sc, bus, "vehicle", port), vehicle, speedup,
                             time_limit_s or sc.time_limit_s, sc.sensor.rate_hz,
                             start_timeout_s=LOCKSTEP_START_S if lockstep else 30.0, lockstep=lockstep,
                             guidance_rate_hz=sc.mission.guidance_rate_hz)
    return service.run()


def run_vehicle_mavlink(scenario_path: str, vehicle: str, port: int, speedup: float, seed: int | None,
                        urls: list[str], home: str | None, bus: BusConfig | None = None,
                        signing_key: str | None = None) -> int:
    """The simulated aircraft behind a MAVLink face (one or more links), detections on the bus."""
    from bridge.geodesy import LocalFrame
    from bridge.mavlink_link import LinkError, LinkSpec, load_signing_key, open_link
    from panelnav.fly import simulated_vehicle
    from sim_vehicle.mavlink_face import COMPONENT_ID, SYSTEM_ID, ArduPlaneFace
    from sim_vehicle.service import MavlinkVehicleService

    sc = load_scenario(scenario_path)
    try:
        frame = LocalFrame.parse(home) if home else LocalFrame(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
        key = load_signing_key(signing_key) if signing_key else None
        links = [open_link(LinkSpec.parse(url), SYSTEM_ID, COMPONENT_ID, key) for url in urls]
    except (LinkError, ValueError) as exc:
        raise UserError(str(exc)) from None
    sim = simulated_vehicle(sc, sc.seed if seed is None else seed)
    face = ArduPlaneFace(sim, links, frame, gcs_timeout_s=sc.vehicle.lost_link_s)
    service = MavlinkVehicleService(sim, face, scenario_bus(sc, bus, "vehicle", port), vehicle, speedup,
                                    sc.time_limit_s, sc.sensor.rate_hz)
    return service.run()


def run_bridge(autopilot: str, vehicle: str, port: int, home: str | None, scenario_path: str | None,
               allow_any_type: bool, heartbeat_timeout_s: float, bus: BusConfig | None = None,
               takeoff_m: float | None = None, signing_key: str | None = None) -> int:
    """`panelnav bridge`: link checked and autopilot identified before the bus opens."""
    from bridge.geodesy import DEFAULT_HOME, LocalFrame
    from bridge.mavlink_bridge import BridgeParams, BridgeService, connect
    from bridge.mavlink_link import LinkError, LinkSpec, load_signing_key

    sc = load_scenario(scenario_path) if scenario_path else None
    try:
        if home:
            frame = LocalFrame.parse(home)
        elif sc is not None:
            frame = LocalFrame(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
        else:
            frame = LocalFrame(*DEFAULT_HOME)
        spec = LinkSpec.parse(autopilot)
        key = load_signing_key(signing_key) if signing_key else None
    except (LinkError, ValueError) as exc:
        raise UserError(str(exc)) from None
    params = BridgeParams(frame, allow_any_type=allow_any_type, heartbeat_timeout_s=heartbeat_timeout_s,
                          signing_key=key)
    if sc is not None:
        ap = sc.aircraft_params
        assert ap is not None
        params = BridgeParams(frame, bank_limit_rad=math.radians(ap.max_bank_deg),
                              vrate_limit_mps=sc.vrate_limit_mps(), command_timeout_s=sc.vehicle.lost_link_s,
                              allow_any_type=allow_any_type, heartbeat_timeout_s=heartbeat_timeout_s,
                              signing_key=key)
    try:
        link, who = connect(spec, params)
        if takeoff_m is not None:
            from bridge.takeoff import takeoff

            log.info("taking off to %g m", takeoff_m)
            takeoff(link, who, takeoff_m)
    except LinkError as exc:
        raise UserError(str(exc)) from None
    log.info("autopilot %s (system %d) on %s", who.autopilot, who.system, spec.device)
    return BridgeService(scenario_bus(sc, bus, "bridge", port), vehicle, spec, params, link, who).run()


def run_sensor(scenario_path: str, vehicle: str, port: int, seed: int | None, bus: BusConfig | None = None) -> int:
    """The scenario's simulated range finder, fed by the bus state (a bridge's)."""
    from sim_vehicle.range_finder import RangeFinder
    from sim_vehicle.sensor_service import SensorService

    sc = load_scenario(scenario_path)
    sensor = RangeFinder(sc.sensor, sc.boxes(), seed=sc.seed if seed is None else seed)
    return SensorService(sensor, scenario_bus(sc, bus, "sensor", port), vehicle, sc.sensor.rate_hz).run()


def run_planner(scenario_path: str, vehicle: str, port: int, bus: BusConfig | None = None,
                lockstep: bool = False) -> int:
    from panelnav.fly import avoidance_planner
    from planner.service import PlannerService

    sc = load_scenario(scenario_path)
    return PlannerService(avoidance_planner(sc), scenario_bus(sc, bus, "planner", port), vehicle,
                          sc.mission.guidance_rate_hz, lockstep).run()


def run_gs(scenario_path: str | None, vehicle: str, port: int, bus: BusConfig | None = None) -> int:
    from ground_station.service import GroundStationService
    from ground_station.station import Limits
    from panelnav.fly import station_limits

    sc = load_scenario(scenario_path) if scenario_path else None
    limits, cruise, params = Limits(), 22.0, None
    if sc is not None:
        limits, cruise, params = station_limits(sc), sc.start.airspeed_mps, sc.gs
    return GroundStationService(scenario_bus(sc, bus, "gs", port), vehicle, limits, cruise, params).run()
