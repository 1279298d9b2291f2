"""MAVProxy (the ground station from PyPI, scripted on its console) against
the simulator's ArduPlane face: it behaves like ArduPlane for a GCS (issue 14).

Checked: the parameter list arrives (MAVLink FTP refused at once, so no
timeouts), a parameter is set and read back; GUIDED, a guided point
(DO_REPOSITION), a speed change and RTL are accepted; disarming in flight is
refused with ArduPlane's words; a mode the face does not fly and an RC
override get a STATUSTEXT; the mission download is an empty mission; the
telemetry log holds GPS_RAW_INT, BATTERY_STATUS and HOME_POSITION.
The vehicle and MAVProxy are started here and stopped by PID; every wait is bounded.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from panelnav.chain import stop_process
from tests.conftest import SCENARIOS
from tests.netutil import free_port, free_udp_port

MAVPROXY = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")


class Console:
    """MAVProxy with its console on pipes: send a line, wait for a line that matches."""

    def __init__(self, master: str, basedir: Path) -> None:
        assert MAVPROXY is not None, "MAVProxy is a test dependency (pip install -e '.[test]')"
        self.proc = subprocess.Popen([MAVPROXY, f"--master={master}", f"--state-basedir={basedir}"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, bufsize=1, start_new_session=True, cwd=basedir)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def expect(self, pattern: str, timeout_s: float = 15.0, after: int = 0) -> str:
        deadline = time.monotonic() + timeout_s
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in self.lines[after:]:
                if rx.search(line):
                    return line
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed /{pattern}/; its last lines:\n" + "\n".join(self.lines[-25:]))

    def write(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def send(self, command: str, pattern: str, timeout_s: float = 15.0) -> str:
        n = len(self.lines)
        self.write(command)
        return self.expect(pattern, timeout_s, after=n)

    def close(self) -> None:
        """``exit`` on the console, then by PID if it lingers; the pipes are closed."""
        stdin = self.proc.stdin
        if stdin is not None and not stdin.closed and self.proc.poll() is None:
            try:
                stdin.write("exit\n")
                stdin.flush()
            except (BrokenPipeError, OSError):
                pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            stop_process(self.proc, 5.0)
        self._reader.join(5.0)  # the process is gone: its output ends
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None and not pipe.closed:
                with contextlib.suppress(OSError):
                    pipe.close()


@pytest.fixture
def face_and_mavproxy(tmp_path):
    udp = free_udp_port()
    vehicle = subprocess.Popen([sys.executable, "-m", "panelnav.cli", "vehicle", str(SCENARIOS / "paper-1.yaml"),
                                "--port", str(free_port()), "--mavlink", f"udpout:127.0.0.1:{udp}"],
                               stdin=subprocess.DEVNULL, start_new_session=True)
    console = Console(f"udpin:127.0.0.1:{udp}", tmp_path)
    try:
        console.expect(r"Detected vehicle 1:1", 60.0)
        yield console, tmp_path
    finally:
        console.close()
        stop_process(vehicle)


def test_mavproxy_sees_the_face_behave_like_arduplane(face_and_mavproxy):
    console, basedir = face_and_mavproxy
    console.expect(r"Received \d+ parameters", 30.0)  # MAVProxy fetches at start: FTP refused, then the list
    assert not any("FTP: request timed out" in line for line in console.lines)
    console.write("param set TKOFF_ALT 77")  # MAVProxy prints nothing for a set: read it back
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            console.send("param show TKOFF_ALT", r"TKOFF_ALT\s+77", 1.0)
            break
        except AssertionError:
            continue
    else:
        raise AssertionError("TKOFF_ALT never read back as 77")
    console.send("mode GUIDED", r"DO_SET_MODE: ACCEPTED")
    console.send("guided -35.36 149.17 200", r"DO_REPOSITION: ACCEPTED")
    n = len(console.lines)
    console.send("disarm", r"COMPONENT_ARM_DISARM: FAILED")
    console.expect(r"Disarm: not while flying", 5.0, after=n)
    console.send("setspeed 25", r"DO_CHANGE_SPEED: ACCEPTED")
    n = len(console.lines)
    console.send("mode FBWB", r"DO_SET_MODE: DENIED")
    console.expect(r"Mode FBWB not available", 5.0, after=n)
    console.send("rc 3 1500", r"RC override ignored")
    console.send("wp list", r"Requesting 0 waypoints")
    console.write("long GET_HOME_POSITION")  # answered with HOME_POSITION (in the log below)
    console.send("long REQUEST_AUTOPILOT_CAPABILITIES 1", r"REQUEST_AUTOPILOT_CAPABILITIES: ACCEPTED")
    console.send("rtl", r"Mode RTL")
    console.close()
    kinds = set()
    log = mavutil.mavlink_connection(str(basedir / "mav.tlog"))
    try:
        for _ in range(200_000):  # bounded: the log of a minute's flight
            msg = log.recv_match()
            if msg is None:
                break
            kinds.add(msg.get_type())
    finally:
        log.close()
    assert {"GPS_RAW_INT", "BATTERY_STATUS", "HOME_POSITION", "PARAM_VALUE"} <= kinds, sorted(kinds)
