"""Against the real thing: ArduPlane SITL, when ``PANELNAV_SITL_ARDUPLANE``
names its binary (``build/sitl/bin/arduplane`` of an ArduPilot checkout;
``PANELNAV_SITL_DEFAULTS`` may name a parameter file, e.g.
``Tools/autotest/models/plane.parm``). The bridge takes off, the gs and the
planner command it in GUIDED over TCP, and the aircraft follows the planner's
heading. Skipped, with that reason, when no binary is given."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.geodesy import DEFAULT_HOME
from panelnav.chain import bridge_request, wait_port
from tests.conftest import SCENARIOS
from tests.netutil import free_port, wait_for
from tests.taps import Tap

SITL = os.environ.get("PANELNAV_SITL_ARDUPLANE")
pytestmark = pytest.mark.skipif(not SITL or not Path(SITL).is_file(),
                                reason="set PANELNAV_SITL_ARDUPLANE to an ArduPlane SITL binary to run")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def test_arduplane_sitl_takes_off_and_follows_the_planners_heading_in_guided(tmp_path):
    scenario = str(SCENARIOS / "paper-1.yaml")
    lat, lon, alt = DEFAULT_HOME
    sitl_cmd = [SITL, "--model", "plane", "--home", f"{lat},{lon},{alt},180", "-I0", "--speedup", "1"]
    if os.environ.get("PANELNAV_SITL_DEFAULTS"):
        sitl_cmd += ["--defaults", os.environ["PANELNAV_SITL_DEFAULTS"]]
    port = free_port()
    base = [sys.executable, "-m", "panelnav.cli"]
    procs: list[subprocess.Popen] = []
    tap = None
    try:
        procs.append(subprocess.Popen(sitl_cmd, cwd=tmp_path, start_new_session=True, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        assert wait_port(5760, 60.0), "SITL did not open tcp:127.0.0.1:5760"
        bridge = subprocess.Popen([*base, "bridge", "--autopilot", "tcp:127.0.0.1:5760", "--takeoff", "120",
                                   "--scenario", scenario, f"--home={lat},{lon},{alt}", "--port", str(port)],
                                  start_new_session=True)  # the bridge hosts the bus
        procs.append(bridge)
        # bounded by the take-off, and over at once if the bridge gives up
        assert wait_for(lambda: wait_port(port, 0.1) or bridge.poll() is not None, 240.0)
        assert bridge.poll() is None, "the bridge exited during take-off (its error is above)"
        assert wait_port(port, 1.0), "the bridge did not get past take-off"
        for role in (["sensor", scenario], ["planner", scenario], ["gs", "--scenario", scenario]):
            procs.append(subprocess.Popen([*base, *role, "--port", str(port)], start_new_session=True))
        tap = Tap(port)
        assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states), 60.0)
        time.sleep(30.0)
        status = bridge_request("status", "uav1", port)
        assert status["engaged"] and status["counters"]["accepted"] > 20 and status["counters"]["rejected"] == 0
        planner_cmds = [c for c in tap.commands if c.source == "planner"]
        last = planner_cmds[-1]
        heading_now = tap.states[-1].heading_rad
        error = abs((heading_now - last.heading_rad + math.pi) % (2 * math.pi) - math.pi)
        assert math.degrees(error) < 20.0
    finally:
        if tap is not None:
            tap.close()
        for proc in reversed(procs):
            _stop(proc)
