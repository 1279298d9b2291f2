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

    # -- the autopilot ----------------------------------------------------------
    def _start_arduplane(self) -> str:
        assert ARDUPLANE is not None
        lat, lon, alt, hdg = sitl_home(self.sc)
        defaults = os.environ.get("PANELNAV_SITL_DEFAULTS") or str(
            Path(ARDUPLANE).resolve().parents[3] / "Tools" / "autotest" / "models" / "plane.parm")
        cmd = [ARDUPLANE, "--model", "plane", "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},{hdg:.0f}", "-I0",
               "--speedup", f"{self.speedup:g}", "-w", "--defaults", defaults]
        self.procs["autopilot"] = subprocess.Popen(cmd, cwd=self.workdir, start_new_session=True,
                                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert wait_port(5760, 60.0), "ArduPlane SITL did not open tcp:127.0.0.1:5760"
        return "tcp:127.0.0.1:5760"

    def _start_px4(self) -> str:
        assert PX4 is not None
        root = self.workdir / "px4-rootfs"
        shutil.rmtree(root, ignore_errors=True)
        shutil.copytree(Path(PX4).resolve().parents[1] / "rootfs", root, dirs_exist_ok=True, symlinks=True)
        for stale in ("parameters.bson", "parameters_backup.bson", "dataman"):
            (root / stale).unlink(missing_ok=True)
        lat, lon, _, _ = sitl_home(self.sc)
        # SIH takes its home as SIH_LOC_LAT0/LON0 in 1e-7 degrees; its ground stays at SIH_LOC_H0
        env = {**os.environ, "PX4_SIM_MODEL": "sihsim_airplane", "PX4_SIMULATOR": "sihsim",
               "PX4_HOME_LAT": str(round(lat * 1e7)), "PX4_HOME_LON": str(round(lon * 1e7))}
        self.procs["autopilot"] = subprocess.Popen([str(Path(PX4).resolve()), "-d"], cwd=root, env=env,
                                                   start_new_session=True, stdout=subprocess.DEVNULL,
                                                   stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        return "udpin:127.0.0.1:14540"

    # -- the chain ----------------------------------------------------------------
    def start(self, takeoff: bool = True, timeout_s: float = 300.0) -> None:
        url = self._start_arduplane() if self.kind == "arduplane" else self._start_px4()
        base = [sys.executable, "-m", "panelnav.cli"]
        common = ["--port", str(self.port)]
        take = ["--takeoff", f"{self.sc.start.position_m[2]:g}"] if takeoff else []
        if self.kind == "px4":  # the scenario's home on SIH's ground
            take.append(f"--home={self.sc.home.lat_deg},{self.sc.home.lon_deg},{PX4_GROUND_AMSL_M}")
        # the README's recipe: the bridge hosts the bus, the others connect to it
        bridge = subprocess.Popen([*base, "bridge", "--autopilot", url, *take, "--scenario", self.scenario_path,
                                   "--heartbeat-timeout", "60", *common], start_new_session=True)
        self.procs["bridge"] = bridge
        assert wait_for(lambda: wait_port(self.port, 0.1) or bridge.poll() is not None, timeout_s)
        assert bridge.poll() is None, "the bridge exited before it joined the bus (its error is above)"
        self.tap = Tap(self.port)
        from bridge.bus import Subscriber

        Subscriber(self.tap.session, Keys("uav1").guidance, Guidance, self.guidance.append, "uav1")
        for role, args in (("sensor", ["sensor", self.scenario_path]), ("planner", ["planner", self.scenario_path]),
                           ("gs", ["gs", "--scenario", self.scenario_path])):
            self.procs[role] = subprocess.Popen([*base, *args, *common], start_new_session=True,
                                                stdin=subprocess.DEVNULL)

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


def choices(sc: Scenario, positions: np.ndarray) -> frozenset[int]:
    """The true boxes the flight passed over (inside their footprint): the over/around choices."""
    over = set()
    for index, box in enumerate(sc.boxes()):
        if len(positions) == 0:
            break
        local = box.to_local(positions)
        if np.any((np.abs(local[:, 0]) < box.size[0] / 2) & (np.abs(local[:, 1]) < box.size[1] / 2)):
            over.add(index)
    return frozenset(over)
