"""`panelnav bench chain`: latency state → guidance → command through the
three processes at operating rates (vehicle at real time).

A tap in this process timestamps, on one monotonic clock, the arrival of each
`State`, of the `Guidance` computed for it (same vehicle time ``t``) and of the
`Command` the ground station sent for that guidance (stamped with the same
``t``), and reports p50 / p99 / max of state → command and state → guidance,
with the message rates seen. Baseline in the same run: the bus round trip
alone (state published here, echoed by nobody: the tap's own loopback
subscription), so the ratio shows what the chain adds to Zenoh itself.

Saturation (`saturation`): each process alone on a bus this process
listens on, its input flooded (the planner with states, each one due for
guidance; the ground station with fresh guidance; the vehicle with its clock
unpaced), and its output counted: what it handles per second at most.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bridge.bus import BusConfig, Publisher, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, Guidance, KnownBoxes, State
from bridge.service import freeze_startup_heap
from panelnav.supervisor import ChainProcesses, stop_process, wait_port
from sim_vehicle.simulation import DT_S

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-2.yaml"
MAX_BENCH_S = 1800.0
"""Wall seconds `bench chain` runs at most when no ``--duration`` is given."""
MAX_FLIGHTS = 20


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def latency_stats(samples: list[float]) -> dict[str, float]:
    a = np.array(samples) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


def run_chain_bench(duration_s: float | None = None, scenario: str | None = None, samples: int = 3000,
                    speedup: float = 2.0, saturation_s: float = 5.0) -> dict[str, Any]:
    """Fly the scenario through the three processes (free running, at ``speedup``)
    until ``samples`` state → command latencies are taken, or ``duration_s`` of
    wall time (default: as long as the samples take, at most 30 min) has passed.

    Only samples taken while the mission is in progress count (the map is still
    changing); when a flight completes the chain is stopped and the scenario
    flown again on a new port. At ×2 (the default) paper-2 gives about 2,400
    samples per flight, in 2 minutes; the planner's load (scans folded in,
    re-solves) is twice that of real time, so the tail is not a kind one."""
    budget = duration_s if duration_s is not None else MAX_BENCH_S
    keys = Keys("uav1")
    lock = threading.Lock()
    state_at: dict[float, float] = {}
    to_guidance: list[float] = []
    to_command: list[float] = []
    counts = {"state": 0, "guidance": 0, "command": 0, "map_changes": 0}
    flights = 0
    boxes_seen: list[tuple] = [()]
    done = threading.Event()
    complete = threading.Event()

    def on_state(m: State) -> None:
        with lock:
            state_at[m.t] = time.monotonic()
            counts["state"] += 1

    def on_guidance(m: Guidance) -> None:
        now = time.monotonic()
        with lock:
            counts["guidance"] += 1
            if m.complete:
                complete.set()
            elif m.t in state_at:
                to_guidance.append(now - state_at[m.t])

    def on_command(m: Command) -> None:
        now = time.monotonic()
        with lock:
            counts["command"] += 1
            if m.source == "planner" and m.t in state_at and not complete.is_set():
                to_command.append(now - state_at[m.t])
                if len(to_command) >= samples:
                    done.set()

    def on_map(m: KnownBoxes) -> None:
        key = tuple((tuple(b.center_m), tuple(b.size_m), b.height_m, b.yaw_deg) for b in m.boxes)
        with lock:
            if key != boxes_seen[0]:
                boxes_seen[0] = key
                counts["map_changes"] += 1

    freeze_startup_heap()  # the tap's own collections must not show as the chain's latency
    started = time.monotonic()
    wall_sampling = 0.0
    while not done.is_set() and time.monotonic() - started < budget and flights < MAX_FLIGHTS:
        flights += 1
        complete.clear()
        with lock:
            state_at.clear()
            boxes_seen[0] = ()
        port = free_port()
        chain = ChainProcesses(str(scenario or DEFAULT_SCENARIO), "uav1", port, speedup=speedup, seed=None)
        chain.start_all(timeout_s=60.0)
        try:
            with open_session(BusConfig.embedded_connector(port)) as session:
                subs = [Subscriber(session, keys.state, State, on_state, "uav1"),
                        Subscriber(session, keys.guidance, Guidance, on_guidance, "uav1"),
                        Subscriber(session, keys.command, Command, on_command, "uav1"),
                        Subscriber(session, keys.map, KnownBoxes, on_map, "uav1")]
                t0 = time.monotonic()
                while not (done.is_set() or complete.is_set()) and time.monotonic() - started < budget:
                    done.wait(0.1)
                    if any(p.poll() is not None for p in chain.procs.values()):
                        break  # a process ended (the vehicle's time limit): this flight is over
                wall_sampling += time.monotonic() - t0
                for s in subs:
                    s.undeclare()
        finally:
            chain.stop_all()
    baseline = _bus_round_trip()
    return {"duration_s": wall_sampling, "speedup": speedup, "flights": flights,
            "state_to_guidance": latency_stats(to_guidance), "state_to_command": latency_stats(to_command),
            "bus_one_hop": baseline, "map_changes": counts["map_changes"],
            "rates_hz": {k: counts[k] / max(wall_sampling, 1e-9) for k in ("state", "guidance", "command")},
            "saturation": saturation(saturation_s, scenario)}


def saturation(duration_s: float = 5.0, scenario: str | None = None) -> dict[str, dict[str, float]]:
    """Messages per second each process handles when its input never stops."""
    path = str(scenario or DEFAULT_SCENARIO)
    return {"planner": _flood(path, "planner", duration_s), "gs": _flood(path, "gs", duration_s),
            "vehicle": _flood(path, "vehicle", duration_s)}


def _flood(path: str, role: str, duration_s: float) -> dict[str, float]:
    import subprocess
    import sys

    port = free_port()
    keys = Keys("uav1")
    counts = {"in": 0, "out": 0}
    out_kind, out_key = {"planner": (Guidance, keys.guidance), "gs": (Command, keys.command),
                         "vehicle": (State, keys.state)}[role]
    argv = [sys.executable, "-m", "panelnav.cli", role, *(["--scenario", path] if role == "gs" else [path]),
            "--port", str(port)]
    if role == "vehicle":
        argv += ["--speedup", "1e9"]
        bus = BusConfig.embedded_connector(port)
    else:
        bus = BusConfig.embedded_listener(port)

    def on_out(_: Any) -> None:
        counts["out"] += 1

    if role == "vehicle":
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True)
        if not wait_port(port, 60.0):
            proc.kill()
            proc.wait(10)
            raise RuntimeError(f"the vehicle did not open 127.0.0.1:{port} within 60 s")
    with open_session(bus) as session:
        if role != "vehicle":
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            sub = Subscriber(session, out_key, out_kind, on_out, "uav1")
            pub_state = Publisher(session, keys.state, reliable=True)
            pub_guidance = Publisher(session, keys.guidance, reliable=True)
            pub_command = Publisher(session, keys.command, reliable=True)
            t = 0.0
            deadline = time.monotonic() + 60.0
            while counts["out"] == 0 and time.monotonic() < deadline:  # until the process answers
                t = _feed(role, t, pub_state, pub_guidance, pub_command)
                time.sleep(0.01)
            counts.update({"in": 0, "out": 0})
            start = time.monotonic()
            while time.monotonic() - start < duration_s:
                t = _feed(role, t, pub_state, pub_guidance, pub_command)
                counts["in"] += role != "vehicle"
                if role == "vehicle":
                    time.sleep(0.01)
            elapsed = time.monotonic() - start
            out = counts["out"]
            sub.undeclare()
        finally:
            stop_process(proc)
    if role == "vehicle":
        return {"states_out_per_s": out / elapsed, "vehicle_time_per_wall_s": 2 * DT_S * out / elapsed}
    name = {"planner": ("states_in_per_s", "guidance_out_per_s"), "gs": ("guidance_in_per_s", "commands_out_per_s")}
    return {name[role][0]: counts["in"] / elapsed, name[role][1]: out / elapsed}


def _feed(role: str, t: float, pub_state: Publisher, pub_guidance: Publisher, pub_command: Publisher) -> float:
    """One input message for ``role``; each state is 0.1 s later, so each is due for guidance."""
    t += 0.1
    if role == "vehicle":
        pub_command.publish(Command(vehicle="uav1", seq=int(t * 10), t=0.0, heading_rad=math.pi, vrate_mps=0.0,
                                    airspeed_mps=22.0, source="planner"))
        return t
    pub_state.publish(State(vehicle="uav1", seq=int(t * 10), t=t, position_m=[0.0, -50.0, 180.0],
                            velocity_mps=[0.0, -22.0, 0.0], heading_rad=math.pi, airspeed_mps=22.0, vrate_mps=0.0))
    if role == "gs":
        pub_guidance.publish(Guidance(vehicle="uav1", seq=int(t * 10), t=t, heading_rad=math.pi, vrate_mps=0.0,
                                      airspeed_mps=22.0, goal_index=0, known_boxes=0, complete=False))
    return t


def _bus_round_trip(n: int = 2000) -> dict[str, float]:
    """One hop over the embedded bus between two sessions of this process."""
    port = free_port()
    got: list[float] = []
    sent: dict[int, float] = {}
    with open_session(BusConfig.embedded_listener(port)) as a, open_session(BusConfig.embedded_connector(port)) as b:
        sub = Subscriber(b, "panelnav/bench/state", State, lambda m: got.append(time.monotonic() - sent[m.seq]))
        time.sleep(0.3)
        pub = Publisher(a, "panelnav/bench/state", reliable=True)
        for i in range(n):
            sent[i] = time.monotonic()
            pub.publish(State(vehicle="bench", seq=i, t=0.0, position_m=[0.0, 0.0, 0.0], velocity_mps=[0.0, 0.0, 0.0],
                              heading_rad=0.0, airspeed_mps=22.0, vrate_mps=0.0))
            time.sleep(0.0005)
        deadline = time.monotonic() + 5.0
        while len(got) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    return latency_stats(got)


def format_chain_results(r: dict[str, Any]) -> str:
    def line(name: str, s: dict[str, float]) -> str:
        if not s.get("n"):
            return f"  {name}: no samples"
        return f"  {name}: p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms (n={s['n']})"

    rates = ", ".join(f"{k} {v:.1f}/s" for k, v in r["rates_hz"].items())
    return "\n".join([f"chain at x{r['speedup']:g}, free running, {r['flights']} flight(s), {r['duration_s']:.0f} s"
                      f" of wall time ({rates}); the map changed {r['map_changes']} times:",
                      line("state -> guidance", r["state_to_guidance"]),
                      line("state -> command (three processes)", r["state_to_command"]),
                      line("baseline, one bus hop (same run)", r["bus_one_hop"]),
                      "saturation, each process alone with its input flooded:",
                      *(f"  {role}: " + ", ".join(f"{k} {v:,.0f}" for k, v in vals.items())
                        for role, vals in r["saturation"].items())])
