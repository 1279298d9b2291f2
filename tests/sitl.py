"""Real autopilots in the loop for tests: ArduPlane SITL and PX4 SITL (SIH
airplane), found through ``PANELNAV_SITL_ARDUPLANE`` (the ``arduplane``
binary of an ArduPilot build; ``PANELNAV_SITL_DEFAULTS`` its parameter file,
default ``Tools/autotest/models/plane.parm`` beside the checkout) and
``PANELNAV_SITL_PX4`` (the ``bin/px4`` of a ``px4_sitl_default`` build).
Nothing of either is in this repository; the README says how to build them.

`SitlChain` starts the autopilot, `panelnav bridge` (which hosts the bus),
the range finder, the planner and the ground station, exactly as the
README's recipes do, watches the flight on the bus and stops everything by
PID. `choices` and `path_from_start` compare a flight with `panelnav fly`'s.
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.geodesy import LocalFrame
from bridge.keys import Keys
from bridge.messages import Guidance
from panelnav.chain import wait_port
from panelnav.scenario import Scenario, load_scenario
from sim_vehicle.simulation import FlightMonitor
from tests.netutil import free_port, wait_for
from tests.taps import Tap

ARDUPLANE = os.environ.get("PANELNAV_SITL_ARDUPLANE")
PX4 = os.environ.get("PANELNAV_SITL_PX4")
PX4_GROUND_AMSL_M = 32.34
"""SIH's ground altitude (SIH_LOC_H0's default): the bridge's frame stands on it."""
TAKEOFF_RUN_M = 1500.0
"""SITL's home is this far behind the scenario's start, on its heading: the
take-off climbs out towards the start, and the planner takes over before it."""


def arduplane_missing() -> str | None:
    if not ARDUPLANE or not Path(ARDUPLANE).is_file():
        return "set PANELNAV_SITL_ARDUPLANE to an ArduPlane SITL binary (README: real autopilots)"
    return None


def px4_missing() -> str | None:
    if not PX4 or not Path(PX4).is_file():
        return "set PANELNAV_SITL_PX4 to a PX4 SITL bin/px4 (px4_sitl_default, SIH airplane; README)"
    return None


def sitl_home(sc: Scenario) -> tuple[float, float, float, float]:
    """lat, lon, alt, heading of SITL's home: `TAKEOFF_RUN_M` behind the start, on the ground."""
    heading = math.radians(sc.start.heading_deg)
    east = sc.start.position_m[0] - TAKEOFF_RUN_M * math.sin(heading)
    north = sc.start.position_m[1] - TAKEOFF_RUN_M * math.cos(heading)
    lat, lon, alt = LocalFrame(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m).to_geodetic(east, north, 0.0)
    return lat, lon, alt, sc.start.heading_deg % 360.0


AUTOPILOT_URL = {"arduplane": "tcp:127.0.0.1:5760", "px4": "udpin:127.0.0.1:14540"}


def recipe(kind: str, scenario_path: str, speedup: float = 1.0, takeoff: bool = True) -> list[str]:
    """The README's recipe for ``kind`` ("arduplane" or "px4"), as the shell lines
    a user types in the repository's folder. `SitlChain` runs exactly these
    lines (the binaries' paths and the bus port filled in), and
    tests/test_sitl_recipes.py holds the README to them, so the two cannot drift."""
    path = Path(scenario_path)
    sc = load_scenario(path if path.is_absolute() else Path(__file__).resolve().parents[1] / path)
    lat, lon, alt, hdg = sitl_home(sc)
    if kind == "arduplane":
        autopilot = (f"arduplane --model plane --home {lat:.6f},{lon:.6f},{alt:.2f},{hdg:g} -I0 --speedup {speedup:g}"
                     " -w --defaults plane.parm &")
    else:  # SIH takes its home in 1e-7 degrees; its ground stays at SIH_LOC_H0
        autopilot = (f"PX4_SIM_MODEL=sihsim_airplane PX4_SIMULATOR=sihsim PX4_HOME_LAT={round(lat * 1e7)} "
                     f"PX4_HOME_LON={round(lon * 1e7)} px4 -d &")
    take = f" --takeoff {sc.start.position_m[2]:g}" if takeoff else ""
    if kind == "px4" and takeoff:  # the scenario's home on SIH's ground
        take += f" --home={sc.home.lat_deg},{sc.home.lon_deg},{PX4_GROUND_AMSL_M}"
    return [autopilot,
            f"panelnav bridge --autopilot {AUTOPILOT_URL[kind]}{take} --scenario {scenario_path} "
            "--heartbeat-timeout 60 &",
            f"panelnav sensor {scenario_path} &",
            f"panelnav planner {scenario_path} &",
            f"panelnav gs --scenario {scenario_path} &"]


def stop_group(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGINT to the process group, SIGKILL if it lingers; bounded."""
    if proc.poll() is not None:
        return
    with_group = True
    try:
        os.killpg(proc.pid, signal.SIGINT)
    except ProcessLookupError:
        with_group = False
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        if with_group:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout_s)


@dataclass
class Flight:
    reached: bool
    collisions: int
    min_clearance_m: float
    path_m: float
    positions: np.ndarray  # (N, 3) ENU, from the start line on
    states: list


class SitlChain:
    """Autopilot + bridge + sensor + planner + gs for one scenario, watched on the bus."""

    def __init__(self, kind: str, scenario: str, workdir: Path, speedup: float = 1.0) -> None:
        self.kind, self.scenario_path, self.workdir = kind, scenario, workdir
        self.sc = load_scenario(scenario)
        self.speedup = speedup
        self.port = free_port()
        self.procs: dict[str, subprocess.Popen] = {}
        self.tap: Tap | None = None
        self.guidance: list[Guidance] = []

    # -- the recipe, run --------------------------------------------------------
    def _argv(self, line: str) -> tuple[list[str], dict[str, str]]:
        """One recipe line as an argv and its environment: ``panelnav`` is this
        interpreter's CLI on the test's port, the autopilot its binary."""
        words = shlex.split(line.removesuffix("&"))
        env = dict(os.environ)
        while "=" in words[0]:
            name, value = words.pop(0).split("=", 1)
            env[name] = value
        if words[0] == "panelnav":
            return [sys.executable, "-m", "panelnav.cli", *words[1:], "--port", str(self.port)], env
        if words[0] == "arduplane":
            assert ARDUPLANE is not None
            defaults = os.environ.get("PANELNAV_SITL_DEFAULTS") or str(
                Path(ARDUPLANE).resolve().parents[3] / "Tools" / "autotest" / "models" / "plane.parm")
            return [ARDUPLANE, *[defaults if w == "plane.parm" else w for w in words[1:]]], env
        assert words[0] == "px4" and PX4 is not None
        return [str(Path(PX4).resolve()), *words[1:]], env

    def _start_autopilot(self, line: str) -> None:
        argv, env = self._argv(line)
        cwd = self.workdir
        if self.kind == "px4":  # in a fresh copy of its rootfs
            cwd = self.workdir / "px4-rootfs"
            shutil.rmtree(cwd, ignore_errors=True)
            shutil.copytree(Path(PX4).resolve().parents[1] / "rootfs", cwd, dirs_exist_ok=True, symlinks=True)
            for stale in ("parameters.bson", "parameters_backup.bson", "dataman"):
                (cwd / stale).unlink(missing_ok=True)
        self.procs["autopilot"] = subprocess.Popen(argv, cwd=cwd, env=env, start_new_session=True,
                                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                                   stdin=subprocess.DEVNULL)
        if self.kind == "arduplane":
            assert wait_port(5760, 60.0), "ArduPlane SITL did not open tcp:127.0.0.1:5760"

    def start(self, takeoff: bool = True, timeout_s: float = 300.0) -> None:
        autopilot, bridge_line, *others = recipe(self.kind, self.scenario_path, self.speedup, takeoff)
        self._start_autopilot(autopilot)
        # the bridge hosts the bus, the others connect to it
        argv, env = self._argv(bridge_line)
        bridge = subprocess.Popen(argv, env=env, start_new_session=True)
        self.procs["bridge"] = bridge
        assert wait_for(lambda: wait_port(self.port, 0.1) or bridge.poll() is not None, timeout_s)
        assert bridge.poll() is None, "the bridge exited before it joined the bus (its error is above)"
        self.tap = Tap(self.port)
        from bridge.bus import Subscriber

        Subscriber(self.tap.session, Keys("uav1").guidance, Guidance, self.guidance.append, "uav1")
        for role, line in zip(("sensor", "planner", "gs"), others, strict=True):
            argv, env = self._argv(line)
            self.procs[role] = subprocess.Popen(argv, env=env, start_new_session=True, stdin=subprocess.DEVNULL)

    def fly_to_goal(self, timeout_s: float) -> Flight:
        assert self.tap is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not any(g.complete for g in self.guidance):
            dead = [r for r, p in self.procs.items() if p.poll() is not None]
            assert not dead, f"process(es) exited during the flight: {dead}"
            time.sleep(0.5)
        return self.flight()

    def flight(self) -> Flight:
        assert self.tap is not None
        states = list(self.tap.states)
        positions = np.array([s.position_m for s in states]) if states else np.zeros((0, 3))
        positions = positions[from_start_line(self.sc, positions):]
        monitor = FlightMonitor(self.sc.boxes())
        for p in positions:
            monitor.sample(p, 22.0, 0.0)
        path = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1))) if len(positions) > 1 else 0.0
        return Flight(any(g.complete for g in self.guidance), monitor.collisions, monitor.min_clearance, path,
                      positions, states)

    def stop(self) -> None:
        if self.tap is not None:
            self.tap.close()
            self.tap = None
        for role in ("gs", "planner", "sensor", "bridge", "autopilot"):
            proc = self.procs.get(role)
            if proc is not None:
                stop_group(proc)


def from_start_line(sc: Scenario, positions: np.ndarray) -> int:
    """Index of the first position on or past the start's cross-track line."""
    if len(positions) == 0:
        return 0
    heading = math.radians(sc.start.heading_deg)
    along = (positions[:, 0] - sc.start.position_m[0]) * math.sin(heading) + \
        (positions[:, 1] - sc.start.position_m[1]) * math.cos(heading)
    past = np.nonzero(along >= 0.0)[0]
    return int(past[0]) if len(past) else len(positions)


OVER_INSIDE_M = 25.0
"""A box is *overflown* when the track passes at least this far inside its footprint's edges: passing
its end while high and clipping a corner is going round it, not over it (`fly`'s paper-1 track passes
box 1's east end 3-10 m inside the edge, 70 m above its top; ArduPlane's the same end 70-90 m outside)."""


def choices(sc: Scenario, positions: np.ndarray) -> frozenset[int]:
    """The true boxes the flight passed over (at least `OVER_INSIDE_M` inside their footprint): the
    over/around choices."""
    over = set()
    for index, box in enumerate(sc.boxes()):
        if len(positions) == 0:
            break
        local = box.to_local(positions)
        inside = ((np.abs(local[:, 0]) < box.size[0] / 2 - OVER_INSIDE_M)
                  & (np.abs(local[:, 1]) < box.size[1] / 2 - OVER_INSIDE_M))
        if np.any(inside):
            over.add(index)
    return frozenset(over)
