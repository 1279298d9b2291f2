"""Launching and supervising the chain's processes: children started in a
process group of their own (one for the whole chain, so a terminal's Ctrl-C
or hang-up reaches `up` alone, and `up` stops them in order), watched, and
stopped by PID (SIGTERM, then SIGKILL). Each child also follows its parent
(`panelnav.parent_death`): if `up` dies without stopping them, they stop."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from bridge.bus import loopback
from panelnav.errors import UserError
from panelnav.logs import child_args
from panelnav.parent_death import PARENT_ENV

__all__ = ["ChainProcesses", "port_open", "stop_process", "wait_port"]

log = logging.getLogger(__name__)

def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_port(port: int, timeout_s: float, stop: threading.Event | None = None) -> bool:
    """Whether something listens on the port within ``timeout_s`` (False at once when ``stop`` is set)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        if port_open(port):
            return True
        time.sleep(0.05)
    return False


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM (a clean stop: files closed, tokens undeclared), then SIGKILL
    if it is still there after ``timeout_s``; by PID, bounded. (SIGTERM, not
    SIGINT: a child of a shell script may have inherited SIGINT ignored
    until its handlers are installed.)"""
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGTERM)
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
        base = [sys.executable, "-m", "panelnav.cli", *child_args()]  # `up`'s logging options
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
        self.group: int | None = None  # the chain's process group (the first child's PID)

    def start(self, role: str) -> subprocess.Popen:
        """Start ``role`` in the chain's process group (a new one for the first child)."""
        env = os.environ | {PARENT_ENV: str(os.getpid())}
        try:
            proc = subprocess.Popen(self.commands[role], stdin=subprocess.DEVNULL, env=env,
                                    process_group=self.group or 0)
        except PermissionError:  # the group is gone (all its members exited): a new one
            proc = subprocess.Popen(self.commands[role], stdin=subprocess.DEVNULL, env=env, process_group=0)
            self.group = None
        self.group = self.group or proc.pid
        self.procs[role] = proc
        log.info("started %s: pid %d, process group %d", role, proc.pid, self.group)
        return proc

    def start_all(self, timeout_s: float = 30.0, stop: threading.Event | None = None) -> None:
        """The vehicle (the bus host) first, the others once its port is open;
        returns early, with what has started, when ``stop`` is set."""
        self.start("vehicle")
        if not wait_port(self.port, timeout_s, stop):
            if stop is not None and stop.is_set():
                return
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
        if self.procs:
            log.info("chain stopped: %s", ", ".join(f"{r} exit {p.returncode}" for r, p in self.procs.items()))

    def dead(self) -> list[str]:
        return [role for role, p in self.procs.items() if p.poll() is not None]
