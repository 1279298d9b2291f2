"""`panelnav up`: the chain as separate processes, watched from a bus client
that records the flight and leaves the same files as `panelnav fly`.

A stop signal (SIGTERM, SIGINT, SIGHUP) ends the watch at once: the children
are stopped (by PID, in order), the recording is finished, and the flight so
far is written as usual with ``outcome: interrupted``. So is a flight whose
chain lost a process (``failure`` says which; `up` then exits with an error)."""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from bridge.bus import DEFAULT_PORT, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, Detections, Guidance, KnownBoxes, State
from bridge.stop_signals import signal_name, stop_on_signals
from panelnav.bus_roles import bus_for
from panelnav.errors import UserError
from panelnav.processes import LOCKSTEP_START_S, scenario_bus
from panelnav.progress import Progress
from panelnav.scenario import load_scenario
from panelnav.supervisor import ChainProcesses, port_open

__all__ = ["run_up"]

log = logging.getLogger(__name__)

def run_up(scenario_path: str, speedup: float, out: str | None, vehicle: str = "uav1", port: int = DEFAULT_PORT,
           seed: int | None = None, status: bool = True, record: bool = True, lockstep: bool = True,
           mavlink: tuple[str | list[str], str] | None = None, secure: str | None = None,
           stop: threading.Event | None = None, view_port: int | None = None) -> dict[str, Any]:
    """Start the chain, watch it, stop it when the scenario ends; leave the same files as `fly`.

    Lockstep by default (the vehicle waits for each answer), so `up` and `fly`
    see the same flight in vehicle time whatever the machine's speed. A stop
    signal, or ``stop`` set, ends it early with ``outcome: interrupted``
    (``summary["signal"]`` names the signal)."""
    stop = stop or threading.Event()
    with stop_on_signals(stop, "the chain") as received:
        return _run_up(scenario_path, speedup, out, vehicle, port, seed, status, record, lockstep, mavlink,
                       secure, stop, received, view_port)


def _run_up(scenario_path: str, speedup: float, out: str | None, vehicle: str, port: int, seed: int | None,
            status: bool, record: bool, lockstep: bool, mavlink: tuple[str | list[str], str] | None,
            secure: str | None, stop: threading.Event, received: list[int],
            view_port: int | None = None) -> dict[str, Any]:
    from panelnav.flight_io import write_flight
    from panelnav.fly import LOG_COLUMNS, FlightLog, FlightResult, flight_summary, guidance_step_s
    from panelnav.plotting import draw_figures
    from planner.obstacles import box_from_spec
    from sim_vehicle.simulation import FlightMonitor

    sc = load_scenario(scenario_path)
    if port_open(port):
        raise UserError(f"tcp/127.0.0.1:{port} is in use (another chain?); pick another with --port")
    lockstep = lockstep and mavlink is None  # MAVLink has no lockstep: the aircraft flies on
    chain = ChainProcesses(scenario_path, vehicle, port, speedup, seed, lockstep, mavlink, secure)
    if view_port is not None:  # `up --view`: `panelnav view` beside the chain, one more bus client
        from panelnav.view import view_command

        if port_open(view_port):
            raise UserError(f"127.0.0.1:{view_port} is in use; pick another Foxglove port with --foxglove-port")
        chain.commands["view"] = view_command(scenario_path, vehicle, port, view_port, secure)
    keys = Keys(vehicle)
    result = FlightResult(sc)
    step_s = guidance_step_s(sc)
    flight_log = FlightLog(result, sc.vrate_limit_mps(), step_s)
    monitor = FlightMonitor(sc.boxes())
    latest: dict[str, Any] = {"guidance": None, "command": None, "complete": False}
    states: list[State] = []
    scan_hits: dict[float, int] = {}  # per scan, by its vehicle time (`State.scan_t` names the newest)

    def on_state(m: State) -> None:
        states.append(m)

    def on_guidance(m: Guidance) -> None:
        latest["guidance"] = m
        latest["complete"] = latest["complete"] or m.complete

    def on_command(m: Command) -> None:
        latest["command"] = m

    def on_map(m: KnownBoxes) -> None:
        flight_log.boxes(m.t, [box_from_spec(b) for b in m.boxes])

    def on_detections(m: Detections) -> None:
        scan_hits[m.t] = len(m.range_m)

    from panelnav.record import McapRecorder

    out_path = Path(out or f"out/{sc.name}-up")
    recorder = McapRecorder(out_path / "flight.mcap") if record else None
    if recorder is not None:  # the Foxglove view's channels in the recording too
        from panelnav.foxglove_scene import scene_for_scenario

        recorder.scene = scene_for_scenario(sc, vehicle)
    wall0 = time.monotonic()
    progress = Progress() if status else None
    processed = 0
    last_row_t = -math.inf
    hits = 0
    failure = ""
    log.info("up: %s at x%g on tcp/127.0.0.1:%d, vehicle %s, writing %s", sc.name, speedup, port, vehicle, out_path)
    try:
        chain.start_all(stop=stop)
        if not stop.is_set():  # a stop signal during the start: nothing to watch
            with open_session(scenario_bus(sc, bus_for("recorder", port, secure=secure), "recorder", port),
                              stop=stop) as session:
                subs = [Subscriber(session, keys.state, State, on_state, vehicle),
                        Subscriber(session, keys.guidance, Guidance, on_guidance, vehicle),
                        Subscriber(session, keys.command, Command, on_command, vehicle),
                        Subscriber(session, keys.map, KnownBoxes, on_map, vehicle),
                        Subscriber(session, keys.detections, Detections, on_detections, vehicle)]
                if recorder is not None:
                    subs.append(session.declare_subscriber(keys.everything, recorder.on_sample))
                # lockstep may run slower than `speedup`: allow it down to real time
                slack = LOCKSTEP_START_S + sc.time_limit_s if lockstep else 60.0
                wall_limit = time.monotonic() + sc.time_limit_s / speedup + slack
                while time.monotonic() < wall_limit and not stop.is_set():
                    stop.wait(0.05)
                    new, processed = states[processed:], len(states)
                    for st in new:
                        pos = np.array(st.position_m)
                        d = monitor.sample(pos, st.airspeed_mps, st.vrate_mps)
                        g, c = latest["guidance"], latest["command"]
                        if st.t - last_row_t >= step_s - 1e-9 and g is not None:
                            last_row_t = st.t
                            if st.scan_t is not None:  # the newest scan before this state (the vehicle's own sensor)
                                hits = scan_hits.get(st.scan_t, hits)
                            elif scan_hits:  # a separate sensor process (behind a bridge): the newest scan received
                                hits = next(reversed(scan_hits.values()))
                            flight_log.row(
                                st.t, st.position_m, st.heading_rad, st.airspeed_mps, st.vrate_mps, st.bank_rad,
                                (g.heading_rad, g.vrate_mps, g.airspeed_mps),
                                (c.heading_rad, c.vrate_mps, c.airspeed_mps) if c else (math.nan,) * 3, hits,
                                g.known_boxes, g.goal_index, d, st.mode)
                    if progress is not None and states:
                        st = states[-1]
                        dist = float(np.linalg.norm(np.array(st.position_m) - np.array(sc.goals[-1])))
                        mode = latest["command"].source if latest["command"] else "-"
                        progress.update(f"  t {st.t:6.1f} s  pos ({st.position_m[0]:7.1f}, {st.position_m[1]:7.1f},"
                                        f" {st.position_m[2]:6.1f})  cmd {mode:<7}  to goal {dist:6.0f} m")
                    if latest["complete"] or (states and states[-1].t >= sc.time_limit_s - 0.05):
                        break
                    if chain.dead() and not stop.is_set():
                        failure = f"chain process(es) exited early: {', '.join(chain.dead())}"
                        break
                for sub in subs:
                    sub.undeclare()
    finally:
        if progress is not None:
            progress.finish()
        chain.stop("view")  # not one of the chain's own roles: stop_all leaves it
        chain.stop_all()
        if recorder is not None:
            recorder.close()
    interrupted = (stop.is_set() or bool(failure)) and not latest["complete"]
    if interrupted:
        log.warning("up: interrupted at vehicle time %.1f s (%s); writing the flight so far",
                    states[-1].t if states else 0.0, failure or (signal_name(received[0]) if received else "stop"))
    time_s = states[-1].t if states else 0.0
    result.summary = flight_summary(sc, sc.seed if seed is None else seed, bool(latest["complete"]), time_s,
                                    monitor, flight_log.vrate_saturated_s, interrupted) | {
        "speedup": speedup, "lockstep": lockstep, "wall_s": round(time.monotonic() - wall0, 2),
        "processes": list(chain.commands)} | ({"signal": signal_name(received[0])} if received else {}) | (
        {"failure": failure} if failure else {})
    out_dir = write_flight(result, out_path)
    if result.rows:
        cols = {name: result.column(name) for name in LOG_COLUMNS if name != "autopilot_mode"}
        true_boxes = msgspec.to_builtins(sc.obstacles)
        draw_figures(cols, true_boxes, sc.goals, out_dir, f"{sc.name} (up)")
    result.summary["out"] = str(out_dir)
    if recorder is not None:
        result.summary["recorded_messages"] = recorder.written
    if failure:
        raise UserError(f"{failure}; wrote the flight so far to {out_dir}")
    return result.summary
