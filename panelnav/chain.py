"""The chain as separate processes: how each one is built from a scenario,
how `panelnav up` starts and stops them, and the ground-station CLI client.

Embedded default (no external router): the vehicle (or the bridge) hosts the
bus on tcp/127.0.0.1:PORT, the planner, the ground station, `up` and the CLI
are its clients.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bridge.bus import DEFAULT_PORT, BusConfig, BusOpenError, Subscriber, loopback, open_session
from bridge.keys import Keys
from bridge.messages import Command, Guidance, KnownBoxes, State
from panelnav.errors import UserError
from panelnav.scenario import load_scenario

LOCKSTEP_START_S = 120.0
"""In lockstep the vehicle waits this long (wall time) for the planner's first
answer before it flies anyway: a planner on a cold kernel cache compiles first."""


HOST_ROLES = ("vehicle", "bridge")
"""Who hosts the bus by default: the process that owns the aircraft's state."""


def bus_for(role: str, port: int, connect: str | None = None, listen: str | None = None,
            mode: str = "auto", secure: str | None = None) -> BusConfig:
    """How ``role`` joins the bus (see `bridge.bus` for the topology).

    Embedded default: the vehicle or the bridge is the host, a router on
    tcp/127.0.0.1:port only; every other role is its client (no socket of
    its own). ``listen`` / ``connect`` replace the default endpoints
    (containers, several hosts, an external router); a host given only
    ``connect`` becomes a client of that endpoint. ``secure`` (a `panelnav
    certs` folder): mutual TLS as ``role``, and the access rules at the host."""
    listen, connect = listen or None, connect or None  # compose passes "" for "not set"
    if listen is None and connect is None:
        if role in HOST_ROLES and mode != "client":
            listen = loopback(port)
        else:
            connect = loopback(port)
    try:
        config = BusConfig(mode=mode, connect=(connect,) if connect else (),  # type: ignore[arg-type]
                           listen=(listen,) if listen else ())
    except BusOpenError as exc:
        raise UserError(str(exc)) from None
    return dataclasses.replace(config, secure_dir=secure, role=role) if secure else config


def run_vehicle(scenario_path: str, vehicle: str, port: int, speedup: float, seed: int | None,
                bus: BusConfig | None = None, lockstep: bool = False, time_limit_s: float | None = None) -> int:
    from panelnav.fly import simulated_vehicle
    from sim_vehicle.service import VehicleService

    sc = load_scenario(scenario_path)
    sim = simulated_vehicle(sc, sc.seed if seed is None else seed)
    service = VehicleService(sim, bus or bus_for("vehicle", port), vehicle, speedup, time_limit_s or sc.time_limit_s,
                             sc.sensor.rate_hz, start_timeout_s=LOCKSTEP_START_S if lockstep else 30.0,
                             lockstep=lockstep, guidance_rate_hz=sc.mission.guidance_rate_hz)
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
    face = ArduPlaneFace(sim, links, frame)
    service = MavlinkVehicleService(sim, face, bus or bus_for("vehicle", port), vehicle, speedup, sc.time_limit_s,
                                    sc.sensor.rate_hz)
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
                              vrate_limit_mps=min(sc.planner.vrate_limit_mps, ap.vrate_limit_mps),
                              allow_any_type=allow_any_type, heartbeat_timeout_s=heartbeat_timeout_s,
                              signing_key=key)
    try:
        link, who = connect(spec, params)
        if takeoff_m is not None:
            from bridge.takeoff import takeoff

            print(f"panelnav bridge: taking off to {takeoff_m:g} m", file=sys.stderr, flush=True)
            takeoff(link, who, takeoff_m)
    except LinkError as exc:
        raise UserError(str(exc)) from None
    print(f"panelnav bridge: {who.autopilot} (system {who.system}) on {spec.device}", file=sys.stderr, flush=True)
    return BridgeService(bus or bus_for("bridge", port), vehicle, spec, params, link, who).run()


def run_sensor(scenario_path: str, vehicle: str, port: int, seed: int | None, bus: BusConfig | None = None) -> int:
    """The scenario's simulated range finder, fed by the bus state (a bridge's)."""
    from sim_vehicle.range_finder import RangeFinder
    from sim_vehicle.sensor_service import SensorService

    sc = load_scenario(scenario_path)
    sensor = RangeFinder(sc.sensor, sc.boxes(), seed=sc.seed if seed is None else seed)
    return SensorService(sensor, bus or bus_for("sensor", port), vehicle, sc.sensor.rate_hz).run()


def run_planner(scenario_path: str, vehicle: str, port: int, bus: BusConfig | None = None,
                lockstep: bool = False) -> int:
    from planner.mission import AvoidancePlanner
    from planner.service import PlannerService

    sc = load_scenario(scenario_path)
    ap = sc.aircraft_params
    assert ap is not None
    planner = AvoidancePlanner(sc.goals, sc.planner.field_params(), sc.map, sc.mission,
                               airspeed_mps=sc.start.airspeed_mps,
                               vrate_limit_mps=min(sc.planner.vrate_limit_mps, ap.vrate_limit_mps))
    return PlannerService(planner, bus or bus_for("planner", port), vehicle, sc.mission.guidance_rate_hz,
                          lockstep).run()


def run_gs(scenario_path: str | None, vehicle: str, port: int, bus: BusConfig | None = None) -> int:
    from ground_station.service import GroundStationService
    from ground_station.station import Limits

    limits, cruise = Limits(), 22.0
    if scenario_path:
        sc = load_scenario(scenario_path)
        ap = sc.aircraft_params
        assert ap is not None
        limits = Limits(min(sc.planner.vrate_limit_mps, ap.vrate_limit_mps), ap.min_airspeed_mps, ap.max_speed_mps)
        cruise = sc.start.airspeed_mps
    return GroundStationService(bus or bus_for("gs", port), vehicle, limits, cruise).run()


def gs_request(verb: str, args: dict[str, Any], vehicle: str, port: int, timeout_s: float = 3.0,
               connect: str | None = None, secure: str | None = None, role: str = "pilot") -> dict[str, Any]:
    """Ask the running ground station; a clear UserError when nobody answers.
    On a secured bus the CLI is the "pilot" identity (the takeover verbs are
    refused to every other)."""
    return _query(Keys(vehicle).gs(verb), args, port, timeout_s, connect, "ground station", vehicle, secure, role)


def bridge_request(verb: str, vehicle: str, port: int, timeout_s: float = 3.0,
                   connect: str | None = None, secure: str | None = None) -> dict[str, Any]:
    """Ask the running MAVLink bridge (status, engage)."""
    return _query(Keys(vehicle).bridge(verb), {}, port, timeout_s, connect, "MAVLink bridge", vehicle, secure,
                  "pilot")


def _query(key: str, args: dict[str, Any], port: int, timeout_s: float, connect: str | None, who: str,
           vehicle: str, secure: str | None = None, role: str = "pilot") -> dict[str, Any]:
    endpoint = connect or f"tcp/127.0.0.1:{port}"
    if not connect and not _port_open(port):
        raise UserError(f"no chain is running: nothing listens on {endpoint} (start one with `panelnav up`)")
    # a client: it talks through the host it connects to and links to no other
    # process, so a hung one (SIGSTOP) cannot hold up its closing
    config = BusConfig(mode="client", connect=(endpoint,), secure_dir=secure, role=role)
    try:
        with open_session(config) as session:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                replies = list(session.get(key, payload=json.dumps(args).encode(),
                                           timeout=min(1.0, max(0.1, deadline - time.monotonic()))))
                for reply in replies:
                    if reply.ok is not None:
                        return json.loads(reply.ok.payload.to_bytes())
                time.sleep(0.1)
    except zenoh.ZError as exc:
        raise UserError(f"bus error talking to the {who} on {endpoint}: {exc}") from None
    raise UserError(f"no {who} answered for vehicle {vehicle!r} on {endpoint} within {timeout_s:.0f} s")


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _port_open(port):
            return True
        time.sleep(0.05)
    return False


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGINT (a clean stop: files closed, tokens undeclared), then SIGKILL
    if it is still there after ``timeout_s``; by PID, bounded."""
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout_s)


class ChainProcesses:
    """vehicle, planner and gs as child processes, stopped by PID on exit."""

    def __init__(self, scenario_path: str, vehicle: str, port: int, speedup: float, seed: int | None,
                 lockstep: bool = False, mavlink: tuple[str | list[str], str] | None = None,
                 secure: str | None = None) -> None:
        """``mavlink`` = (the vehicle's MAVLink URL or URLs, the bridge's): state and
        commands then go vehicle ⇄ MAVLink ⇄ bridge ⇄ bus, as with a real autopilot."""
        self.port = port
        base = [sys.executable, "-m", "panelnav.cli"]
        common = ["--vehicle", vehicle, "--port", str(port), *(["--secure", secure] if secure else [])]
        self.secure = secure
        seed_args = [] if seed is None else ["--seed", str(seed)]
        step_args = ["--lockstep"] if lockstep else []
        face_urls = [] if not mavlink else [mavlink[0]] if isinstance(mavlink[0], str) else list(mavlink[0])
        face_args = [arg for url in face_urls for arg in ("--mavlink", url)]
        self.commands = {
            "vehicle": [*base, "vehicle", scenario_path, *common, "--speedup", str(speedup), *seed_args, *step_args,
                        *face_args],
            "planner": [*base, "planner", scenario_path, *common, *step_args],
            "gs": [*base, "gs", "--scenario", scenario_path, *common],
        }
        if mavlink:
            # the simulated vehicle hosts this bus (it owns the clock): the bridge joins it
            self.commands["bridge"] = [*base, "bridge", "--autopilot", mavlink[1], "--scenario", scenario_path,
                                       *common, "--connect", loopback(port)]
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, role: str) -> subprocess.Popen:
        proc = subprocess.Popen(self.commands[role], stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[role] = proc
        return proc

    def start_all(self, timeout_s: float = 30.0) -> None:
        self.start("vehicle")
        if not wait_port(self.port, timeout_s):
            self.stop_all()
            raise UserError(f"the vehicle process did not open tcp/127.0.0.1:{self.port} within {timeout_s:.0f} s")
        for role in self.commands:
            if role != "vehicle":
                self.start(role)

    def stop(self, role: str, timeout_s: float = 5.0) -> None:
        proc = self.procs.get(role)
        if proc is not None:
            stop_process(proc, timeout_s)

    def stop_all(self) -> None:
        for role in ("bridge", "gs", "planner", "vehicle"):
            self.stop(role)

    def dead(self) -> list[str]:
        return [role for role, p in self.procs.items() if p.poll() is not None]


def run_up(scenario_path: str, speedup: float, out: str | None, vehicle: str = "uav1", port: int = DEFAULT_PORT,
           seed: int | None = None, status: bool = True, record: bool = True, lockstep: bool = True,
           mavlink: tuple[str | list[str], str] | None = None, secure: str | None = None) -> dict[str, Any]:
    """Start the chain, watch it, stop it when the scenario ends; leave the same files as `fly`.

    Lockstep by default (the vehicle waits for each answer), so `up` and `fly`
    see the same flight in vehicle time whatever the machine's speed."""
    from panelnav.flight_io import write_flight
    from panelnav.fly import LOG_COLUMNS, FlightResult, _box_dict, flight_summary
    from panelnav.plotting import draw_figures
    from planner import Box
    from sim_vehicle.simulation import FlightMonitor

    sc = load_scenario(scenario_path)
    if _port_open(port):
        raise UserError(f"tcp/127.0.0.1:{port} is in use (another chain?); pick another with --port")
    lockstep = lockstep and mavlink is None  # MAVLink has no lockstep: the aircraft flies on
    chain = ChainProcesses(scenario_path, vehicle, port, speedup, seed, lockstep, mavlink, secure)
    keys = Keys(vehicle)
    result = FlightResult(sc)
    monitor = FlightMonitor(sc.boxes())
    latest: dict[str, Any] = {"guidance": None, "command": None, "complete": False}
    states: list[State] = []

    def on_state(m: State) -> None:
        states.append(m)

    def on_guidance(m: Guidance) -> None:
        latest["guidance"] = m
        latest["complete"] = latest["complete"] or m.complete

    def on_command(m: Command) -> None:
        latest["command"] = m

    def on_map(m: KnownBoxes) -> None:
        boxes = [_box_dict(Box(tuple(b.center_m), tuple(b.size_m), b.height_m, b.yaw_deg)) for b in m.boxes]
        result.box_history.append({"t_s": round(m.t, 3), "boxes": boxes})

    from panelnav.record import McapRecorder

    out_path = Path(out or f"out/{sc.name}-up")
    recorder = McapRecorder(out_path / "flight.mcap") if record else None
    wall0 = time.monotonic()
    chain.start_all()
    saturated = 0.0
    processed = 0
    last_status = 0.0
    last_row_t = -math.inf
    try:
        with open_session(bus_for("recorder", port, secure=secure)) as session:
            subs = [Subscriber(session, keys.state, State, on_state, vehicle),
                    Subscriber(session, keys.guidance, Guidance, on_guidance, vehicle),
                    Subscriber(session, keys.command, Command, on_command, vehicle),
                    Subscriber(session, keys.map, KnownBoxes, on_map, vehicle)]
            if recorder is not None:
                subs.append(session.declare_subscriber(keys.everything, recorder.on_sample))
            # lockstep may run slower than `speedup`: allow it down to real time
            slack = LOCKSTEP_START_S + sc.time_limit_s if lockstep else 60.0
            wall_limit = time.monotonic() + sc.time_limit_s / speedup + slack
            while time.monotonic() < wall_limit:
                time.sleep(0.05)
                new, processed = states[processed:], len(states)
                for st in new:
                    pos = np.array(st.position_m)
                    d = monitor.sample(pos, st.airspeed_mps, st.vrate_mps)
                    g, c = latest["guidance"], latest["command"]
                    if st.t - last_row_t >= 0.1 - 1e-9 and g is not None:
                        last_row_t = st.t
                        if abs(g.vrate_mps) >= 3.3 - 1e-9:
                            saturated += 0.1
                        result.rows.append((
                            round(st.t, 3), *st.position_m, math.degrees(st.heading_rad), st.airspeed_mps,
                            st.vrate_mps, math.degrees(st.bank_rad), math.degrees(g.heading_rad), g.vrate_mps,
                            g.airspeed_mps, math.degrees(c.heading_rad) if c else math.nan,
                            c.vrate_mps if c else math.nan, c.airspeed_mps if c else math.nan, 0, g.known_boxes,
                            g.goal_index, d, st.mode))
                if status and states and time.monotonic() - last_status > 0.5:
                    last_status = time.monotonic()
                    st = states[-1]
                    dist = float(np.linalg.norm(np.array(st.position_m) - np.array(sc.goals[-1])))
                    mode = latest["command"].source if latest["command"] else "-"
                    print(f"\r  t {st.t:6.1f} s  pos ({st.position_m[0]:7.1f}, {st.position_m[1]:7.1f},"
                          f" {st.position_m[2]:6.1f})  cmd {mode:<7}  to goal {dist:6.0f} m", end="",
                          file=sys.stderr, flush=True)
                if latest["complete"] or (states and states[-1].t >= sc.time_limit_s - 0.05):
                    break
                if chain.dead():
                    raise UserError(f"chain process(es) exited early: {', '.join(chain.dead())}")
            for sub in subs:
                sub.undeclare()
    finally:
        chain.stop_all()
        if recorder is not None:
            recorder.close()
        if status:
            print(file=sys.stderr)
    time_s = states[-1].t if states else 0.0
    result.summary = flight_summary(sc, sc.seed if seed is None else seed, bool(latest["complete"]), time_s,
                                    monitor, saturated) | {
        "speedup": speedup, "lockstep": lockstep, "wall_s": round(time.monotonic() - wall0, 2),
        "processes": list(chain.commands)}
    out_dir = write_flight(result, out_path)
    if result.rows:
        cols = {name: result.column(name) for name in LOG_COLUMNS if name != "autopilot_mode"}
        true_boxes = [{"center": o.center, "size": o.size, "height": o.height, "yaw_deg": o.yaw_deg}
                      for o in sc.obstacles]
        draw_figures(cols, true_boxes, sc.goals, out_dir, f"{sc.name} (up)")
    result.summary["out"] = str(out_dir)
    if recorder is not None:
        result.summary["recorded_messages"] = recorder.written
    return result.summary

