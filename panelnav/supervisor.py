"""Launching and supervising the chain's processes: children started with
their own session, watched, and stopped by PID (SIGINT, then SIGKILL)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from bridge.bus import loopback
from panelnav.errors import UserError

__all__ = ["ChainProcesses", "port_open", "stop_process", "wait_port"]

def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if port_open(port):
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
