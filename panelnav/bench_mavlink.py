"""`panelnav bench mavlink`: latency through `panelnav bridge`, both ways.

This process plays the autopilot (the simulator's ArduPlane face on UDP,
stepped at real time) and the ground station (a bus session); the bridge is
a separate process between them, as in flight. On one monotonic clock:
- telemetry: a GLOBAL_POSITION_INT written to the wire → the `State` for it
  (same ``time_boot_ms``) arriving on the bus;
- command: a `Command` published on the bus (a new heading each time) → the
  MAV_CMD_GUIDED_CHANGE_HEADING carrying that heading read off the wire.
Baseline in the same run: one MAVLink frame over one loopback UDP hop
between two pymavlink links of this process.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from bridge.bus import BusConfig, Publisher, Subscriber, open_session
from bridge.geodesy import DEFAULT_HOME, LocalFrame
from bridge.keys import Keys
from bridge.mavlink_link import LinkSpec, open_link
from bridge.messages import Command, State
from panelnav.bench_chain import free_port, latency_stats
from panelnav.fly import simulated_vehicle
from panelnav.scenario import load_scenario
from panelnav.supervisor import stop_process, wait_port
from sim_vehicle.mavlink_face import ArduPlaneFace
from sim_vehicle.simulation import DT_S

mav = mavutil.mavlink
DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-1.yaml"


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _TimedFace(ArduPlaneFace):
    """The face, noting when each position frame leaves and each heading command lands."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.position_sent: dict[int, float] = {}
        self.heading_seen: list[tuple[float, float]] = []  # (wall, degrees)

    def _send_one(self, link: mavutil.mavfile, msg_id: int) -> None:
        super()._send_one(link, msg_id)
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self.position_sent[round(self.sim.t * 1000.0)] = time.monotonic()

    def _guided_slew(self, msg: Any, kind: str = "COMMAND_INT") -> int:
        if msg.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING:
            self.heading_seen.append((time.monotonic(), float(msg.param2)))
        return super()._guided_slew(msg, kind)


def run_mavlink_bench(duration_s: float = 20.0) -> dict[str, Any]:
    """Time both directions through a real bridge process for ``duration_s``
    from the first state it relays (at most 60 s more waiting for it)."""
    sc = load_scenario(DEFAULT_SCENARIO)
    sim = simulated_vehicle(sc, 0)
    udp, bus_port = free_udp_port(), free_port()
    face = _TimedFace(sim, [open_link(LinkSpec.parse(f"udpout:127.0.0.1:{udp}"), 1, 1)], LocalFrame(*DEFAULT_HOME))
    keys = Keys("uav1")
    telemetry: list[float] = []
    commands: list[float] = []
    published: list[tuple[float, float]] = []  # (wall, degrees)

    with open_session(BusConfig.embedded_listener(bus_port)) as session:
        def on_state(m: State) -> None:
            sent = face.position_sent.get(round(m.t * 1000.0))
            if sent is not None:
                telemetry.append(time.monotonic() - sent)

        sub = Subscriber(session, keys.state, State, on_state, "uav1")
        pub = Publisher(session, keys.command, reliable=True)
        bridge = subprocess.Popen([sys.executable, "-m", "panelnav.cli", "bridge", "--autopilot",
                                   f"udpin:127.0.0.1:{udp}", "--connect", f"tcp/127.0.0.1:{bus_port}", "--scenario",
                                   str(DEFAULT_SCENARIO)], stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            wait_port(bus_port, 5.0)
            start = time.monotonic()
            next_step = start
            next_cmd = start + 1.0
            k = 0
            # the window opens at the first state through the bridge: a bridge process slow to start (a loaded
            # machine) must not eat the samples; one that never connects ends the run at the bound
            connected: float | None = None
            while True:
                now = time.monotonic()
                if connected is None and telemetry:
                    connected = now
                if (connected is not None and now - connected >= duration_s) or now - start >= duration_s + 60.0:
                    break
                face.poll()
                while next_step <= now:  # vehicle time at real time
                    sim.submit(face.command(DT_S))
                    sim.step()
                    face.send_due()
                    next_step += DT_S
                if now >= next_cmd and bridge.poll() is None:
                    k += 1
                    heading = (180.0 + 7.0 * (k % 2) + 0.01 * k) % 360.0  # a change each time
                    published.append((time.monotonic(), round(heading, 6)))
                    pub.publish(Command(vehicle="uav1", seq=k, t=sim.t, heading_rad=math.radians(heading),
                                        vrate_mps=0.0, airspeed_mps=22.0, source="planner"))
                    next_cmd = now + 0.25
                time.sleep(0.0002)
        finally:
            sub.undeclare()
            stop_process(bridge)
            for link in face.links:
                link.close()
    seen = {round(deg, 2): wall for wall, deg in face.heading_seen}
    for wall, deg in published:
        landed = seen.get(round(deg, 2))
        if landed is not None and landed >= wall:
            commands.append(landed - wall)
    return {"duration_s": duration_s, "telemetry_wire_to_bus": latency_stats(telemetry),
            "command_bus_to_wire": latency_stats(commands), "udp_one_hop": _udp_hop(),
            "commands_published": len(published)}


def _udp_hop(n: int = 2000) -> dict[str, float]:
    port = free_udp_port()
    rx = open_link(LinkSpec.parse(f"udpin:127.0.0.1:{port}"), 1, 1)
    tx = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{port}"), 255, 190)
    got: list[float] = []
    try:
        for i in range(n):
            t0 = time.monotonic()
            tx.mav.command_int_send(1, 1, 0, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0, 1, float(i % 360), 5, 0, 0, 0, 0)
            deadline = t0 + 0.5
            while time.monotonic() < deadline:
                msg = rx.recv_match(type="COMMAND_INT", blocking=True, timeout=0.05)
                if msg is not None:
                    got.append(time.monotonic() - t0)
                    break
    finally:
        rx.close()
        tx.close()
    return latency_stats(got)


def format_mavlink_results(r: dict[str, Any]) -> str:
    def line(name: str, s: dict[str, float]) -> str:
        if not s.get("n"):
            return f"  {name}: no samples"
        return f"  {name}: p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms (n={s['n']})"

    return "\n".join([f"MAVLink bridge at real time for {r['duration_s']:.0f} s:",
                      line("telemetry, wire -> bus State", r["telemetry_wire_to_bus"]),
                      line("command, bus Command -> wire CHANGE_HEADING", r["command_bus_to_wire"]),
                      line("baseline, one MAVLink frame over loopback UDP (same run)", r["udp_one_hop"])])

