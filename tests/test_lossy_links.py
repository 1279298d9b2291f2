"""Delay and loss between the processes (userspace proxies: these kernels
have no netem): the ground side's bus link delayed by 200 ms each way with
stalls, and the MAVLink link over UDP losing 20 % of its datagrams and
reordering 10 %. The chain still flies paper-1 to the goal, in real time,
and no watchdog fires."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from bridge.bus import Subscriber
from bridge.keys import Keys
from bridge.messages import Guidance
from panelnav.chain import stop_process, wait_port
from panelnav.scenario import load_scenario
from sim_vehicle.simulation import FlightMonitor
from tests.conftest import SCENARIOS
from tests.netutil import free_port, free_udp_port
from tests.proxies import DelayProxy, LossyUdpProxy
from tests.taps import Tap

PAPER_1 = str(SCENARIOS / "paper-1.yaml")


def test_paper_1_flies_through_a_slow_bus_and_a_lossy_mavlink_link_without_false_alarms():
    sc = load_scenario(PAPER_1)
    bus, slow_bus = free_port(), free_port()
    face_udp, bridge_udp = free_udp_port(), free_udp_port()
    base = [sys.executable, "-m", "panelnav.cli"]
    procs: list[subprocess.Popen] = []
    delay = DelayProxy(slow_bus, bus, delay_s=0.2, stall_every_s=7.0, stall_s=0.2)
    loss = LossyUdpProxy(face_udp, bridge_udp, loss=0.2, reorder=0.1)
    tap = None
    try:
        procs.append(subprocess.Popen([*base, "vehicle", PAPER_1, "--port", str(bus), "--mavlink",
                                       f"udpout:127.0.0.1:{face_udp}"], stdin=subprocess.DEVNULL,
                                      start_new_session=True))
        assert wait_port(bus, 60.0)
        procs.append(subprocess.Popen([*base, "bridge", "--autopilot", f"udpin:127.0.0.1:{bridge_udp}",
                                       "--scenario", PAPER_1, "--connect", f"tcp/127.0.0.1:{bus}"],
                                      stdin=subprocess.DEVNULL, start_new_session=True))
        ground = ["--connect", f"tcp/127.0.0.1:{slow_bus}"]
        procs.append(subprocess.Popen([*base, "planner", PAPER_1, *ground], stdin=subprocess.DEVNULL,
                                      start_new_session=True))
        procs.append(subprocess.Popen([*base, "gs", "--scenario", PAPER_1, *ground], stdin=subprocess.DEVNULL,
                                      start_new_session=True))
        tap = Tap(bus)
        guidance: list[Guidance] = []
        Subscriber(tap.session, Keys("uav1").guidance, Guidance, guidance.append, "uav1")
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and not any(g.complete for g in guidance):
            assert all(p.poll() is None for p in procs), "a process died"
            time.sleep(0.5)
        monitor = FlightMonitor(sc.boxes())
        contacts = []  # (t, position) where the flight first touched a box, for the failure message
        for st in list(tap.states):
            before = monitor.collisions
            monitor.sample(np.array(st.position_m), st.airspeed_mps, st.vrate_mps)
            if monitor.collisions > before:
                contacts.append((round(st.t, 1), [round(v) for v in st.position_m]))
    finally:
        if tap is not None:
            tap.close()
        for p in reversed(procs):
            stop_process(p)
        delay.close()
        loss.close()
    assert any(g.complete for g in guidance), "the goal was not reached within 240 s"
    link = [f"{e.t:.1f} s {e.kind}: {e.detail}" for e in tap.events if e.kind in ("ack_timeout", "emergency")]
    assert monitor.collisions == 0, f"contacts at {contacts}; min clearance {monitor.min_clearance:.1f} m; {link}"
    # no link alarm; the safety monitor's escapes (kind "emergency") are the flight's, not the link's
    alarms = [e for e in tap.events if e.level == "alarm" and e.kind != "emergency"]
    assert alarms == [], [f"{e.kind}: {e.detail}" for e in alarms]
    assert not any(s.mode == "LOITER" for s in tap.states)
    assert loss.dropped > 100 and loss.reordered > 10 and delay.stalls > 3
