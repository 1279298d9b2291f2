"""`panelnav bench chain`: latency state → guidance → command through the
three processes at operating rates (vehicle at real time).

A tap in this process timestamps, on one monotonic clock, the arrival of each
`State`, of the `Guidance` computed for it (same vehicle time ``t``) and of the
`Command` the ground station sent for that guidance (stamped with the same
``t``), and reports p50 / p99 / max of state → command and state → guidance,
with the message rates seen. Baseline in the same run: the bus round trip
alone (state published here, echoed by nobody: the tap's own loopback
subscription), so the ratio shows what the chain adds to Zenoh itself.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bridge.bus import BusConfig, Publisher, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, Guidance, State
from panelnav.chain import ChainProcesses

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-1.yaml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stats(samples: list[float]) -> dict[str, float]:
    a = np.array(samples) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


def run_chain_bench(duration_s: float = 20.0, scenario: str | None = None) -> dict[str, Any]:
    port = _free_port()
    chain = ChainProcesses(str(scenario or DEFAULT_SCENARIO), "uav1", port, speedup=1.0, seed=None)
    keys = Keys("uav1")
    lock = threading.Lock()
    state_at: dict[float, float] = {}
    to_guidance: list[float] = []
    to_command: list[float] = []
    counts = {"state": 0, "guidance": 0, "command": 0}

    def on_state(m: State) -> None:
        with lock:
            state_at[m.t] = time.monotonic()
            counts["state"] += 1

    def on_guidance(m: Guidance) -> None:
        now = time.monotonic()
        with lock:
            counts["guidance"] += 1
            if m.t in state_at:
                to_guidance.append(now - state_at[m.t])

    def on_command(m: Command) -> None:
        now = time.monotonic()
        with lock:
            counts["command"] += 1
            if m.source == "planner" and m.t in state_at:
                to_command.append(now - state_at[m.t])

    chain.start_all(timeout_s=60.0)
    try:
        with open_session(BusConfig.embedded_connector(port)) as session:
            subs = [Subscriber(session, keys.state, State, on_state, "uav1"),
                    Subscriber(session, keys.guidance, Guidance, on_guidance, "uav1"),
                    Subscriber(session, keys.command, Command, on_command, "uav1")]
            time.sleep(duration_s)
            for s in subs:
                s.undeclare()
    finally:
        chain.stop_all()
    baseline = _bus_round_trip()
    return {"duration_s": duration_s, "state_to_guidance": _stats(to_guidance),
            "state_to_command": _stats(to_command), "bus_one_hop": baseline,
            "rates_hz": {k: v / duration_s for k, v in counts.items()}}


def _bus_round_trip(n: int = 2000) -> dict[str, float]:
    """One hop over the embedded bus between two sessions of this process."""
    port = _free_port()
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
    return _stats(got)


def format_chain_results(r: dict[str, Any]) -> str:
    def line(name: str, s: dict[str, float]) -> str:
        if not s.get("n"):
            return f"  {name}: no samples"
        return f"  {name}: p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms (n={s['n']})"

    rates = ", ".join(f"{k} {v:.1f}/s" for k, v in r["rates_hz"].items())
    return "\n".join([f"chain at real time for {r['duration_s']:.0f} s ({rates}):",
                      line("state -> guidance", r["state_to_guidance"]),
                      line("state -> command (three processes)", r["state_to_command"]),
                      line("baseline, one bus hop (same run)", r["bus_one_hop"])])
