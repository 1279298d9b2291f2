"""The same planner and ground station flying the simulator through its
MAVLink face and `panelnav bridge`, as they would fly ArduPlane: over UDP,
over a serial null modem made of two pseudo-terminals (with garbage on the
wire), through a link cut, a pilot's mode change and a refused command.
Every process is started here and stopped by PID; every wait is bounded."""

from __future__ import annotations

import contextlib
import json
import os
import random
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from bridge.mavlink_link import LinkSpec, open_link
from panelnav.chain import ChainProcesses, bridge_request, gs_request, run_up
from panelnav.errors import UserError
from sim_vehicle.mavlink_face import MODES
from tests.conftest import SCENARIOS
from tests.netutil import free_port, free_udp_port, wait_for
from tests.serial_pair import NullModem
from tests.taps import Tap

mav = mavutil.mavlink
PAPER_1 = str(SCENARIOS / "paper-1.yaml")


def recorded_events(mcap_path) -> list[dict]:
    with open(mcap_path, "rb") as f:
        return [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic.endswith("/events")]


def test_paper_1_through_the_bridge_over_udp_reaches_the_goal(tmp_path):
    port = free_udp_port()
    summary = run_up(PAPER_1, speedup=5.0, out=str(tmp_path / "up"), port=free_port(), status=False,
                     mavlink=(f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"))
    assert summary["reached_goal"] is True and summary["collisions"] == 0
    assert "bridge" in summary["processes"]
    kinds = [e["kind"] for e in recorded_events(tmp_path / "up" / "flight.mcap")]
    assert "mode_request" in kinds
    assert "command_rejected" not in kinds and "link_lost" not in kinds


def _truncated_frame() -> bytes:
    encoder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = encoder.global_position_int_encode(1000, 1, 2, 3, 4, 5, 6, 7, 8).pack(encoder)
    return frame[: len(frame) // 2]


def test_paper_1_over_a_serial_null_modem_with_garbage_on_the_wire_reaches_the_goal(tmp_path):
    modem = NullModem()
    bus_port = free_port()
    status: dict = {}
    stop = threading.Event()

    def spoil() -> None:
        rng = random.Random(7)
        deadline = time.monotonic() + 60.0
        while not stop.is_set() and time.monotonic() < deadline and not status:
            for towards in ("a", "b"):
                modem.inject(bytes(rng.randrange(256) for _ in range(rng.randrange(5, 60))), towards)
                modem.inject(_truncated_frame(), towards)
            if modem.copied > 200_000:  # well into the flight: ask the bridge what it counted
                with contextlib.suppress(UserError):  # not up yet: next round
                    status.update(bridge_request("status", "uav1", bus_port, timeout_s=2.0))
            stop.wait(0.3)

    spoiler = threading.Thread(target=spoil, daemon=True)
    spoiler.start()
    try:
        summary = run_up(PAPER_1, speedup=5.0, out=str(tmp_path / "up"), port=bus_port, status=False,
                         mavlink=(f"serial:{modem.a_path}:57600", f"serial:{modem.b_path}:57600"))
    finally:
        stop.set()
        spoiler.join(5.0)
        modem.close()
    assert summary["reached_goal"] is True and summary["collisions"] == 0
    assert status.get("connected") is True
    assert status["counters"]["bad_frames"] > 0 and status["counters"]["accepted"] > 50


@contextlib.contextmanager
def face_chain(face_urls: list[str], bridge_url: str):
    """paper-1 at ×2 through the simulator's face (its links ``face_urls``) and
    the bridge on ``bridge_url``: the chain and a tap, stopped by PID after."""
    chain = ChainProcesses(PAPER_1, "uav1", free_port(), speedup=2.0, seed=None, mavlink=(face_urls, bridge_url))
    tap = None
    try:
        chain.start_all(timeout_s=60.0)
        tap = Tap(chain.port)
        yield chain, tap
    finally:
        if tap is not None:
            tap.close()
        chain.stop_all()
        for p in chain.procs.values():
            assert p.poll() is not None


@pytest.fixture
def serial_chain():
    """The vehicle's face on a null modem to the bridge, and a second face link
    (UDP) where a "pilot's GCS" (this test) sits."""
    modem = NullModem()
    pilot_port = free_udp_port()
    pilot = open_link(LinkSpec.parse(f"udpin:127.0.0.1:{pilot_port}"), 254, 190)
    try:
        with face_chain([f"serial:{modem.a_path}:57600", f"udpout:127.0.0.1:{pilot_port}"],
                        f"serial:{modem.b_path}:57600") as (chain, tap):
            yield chain, modem, pilot, tap
    finally:
        pilot.close()
        modem.close()


def _status(chain) -> dict:
    return bridge_request("status", "uav1", chain.port, timeout_s=3.0)


def _sent_total(chain) -> int:
    return sum(_status(chain)["counters"]["sent"].values())


def _event(tap: Tap, kind: str, after: int = 0):
    return next((e for e in tap.events[after:] if e.kind == kind), None)


def test_refused_command_pilot_mode_change_and_link_cut_are_reported_and_respected(serial_chain):
    chain, modem, pilot, tap = serial_chain
    assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states), 60.0), "the bridge never got GUIDED"
    assert wait_for(lambda: _status(chain)["counters"]["accepted"] > 5, 20.0)

    # 1. a command the autopilot refuses: above its AIRSPEED_MAX (30 m/s), inside the aircraft's envelope
    n = len(tap.events)
    assert gs_request("takeover", {"airspeed_mps": 35.0}, "uav1", chain.port)["ok"] is True
    assert wait_for(lambda: _event(tap, "command_rejected", n) is not None, 15.0)
    assert "GUIDED_CHANGE_SPEED" in _event(tap, "command_rejected", n).detail
    assert _status(chain)["counters"]["rejected"] >= 1
    assert gs_request("release", {}, "uav1", chain.port)["ok"] is True

    # 2. the pilot's side switches to LOITER: the bridge reports it and stops commanding
    assert pilot.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None  # learn the face's address
    n = len(tap.events)
    pilot.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES["LOITER"])
    assert wait_for(lambda: _event(tap, "pilot_mode_change", n) is not None, 10.0)
    assert _event(tap, "pilot_mode_change", n).level == "alarm"
    assert _status(chain)["engaged"] is False
    # the ground station tells the pilot: the autopilot's own mode, the bridge not commanding, an alarm
    assert wait_for(lambda: _gs_alarm(chain, "pilot_mode_change") is not None, 10.0)
    gs = _gs(chain)
    assert gs["autopilot"]["mode"] == "LOITER" and gs["autopilot"]["bridge_engaged"] is False
    assert "bridge NOT commanding" in _gs_text(chain)
    time.sleep(0.5)  # commands already on the wire land
    before = _sent_total(chain)
    time.sleep(2.0)
    assert _sent_total(chain) == before
    # the pilot acknowledges it: the alarm ends, the bridge still does not command
    assert gs_request("ack", {}, "uav1", chain.port)["acknowledged"] == ["pilot_mode_change"]
    assert _gs_alarm(chain, "pilot_mode_change") is None
    assert _gs(chain)["autopilot"]["bridge_engaged"] is False
    # ... and commands again once GUIDED is chosen on that side
    n = len(tap.events)
    pilot.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES["GUIDED"])
    assert wait_for(lambda: _event(tap, "engaged", n) is not None, 10.0)
    assert wait_for(lambda: _sent_total(chain) > before + 3, 10.0)

    # 3. the cable is cut for 6 s: link lost, the autopilot's failsafe loiters, the link comes back
    n = len(tap.events)
    modem.cut()
    t_cut = time.monotonic()
    assert wait_for(lambda: _event(tap, "link_lost", n) is not None, 10.0)
    assert time.monotonic() - t_cut < 6.0
    assert wait_for(lambda: _gs_alarm(chain, "link_lost") is not None, 5.0)
    time.sleep(max(0.0, 6.0 - (time.monotonic() - t_cut)))
    modem.restore()
    assert wait_for(lambda: _event(tap, "link_restored", n) is not None, 10.0)
    assert wait_for(lambda: any(e.kind == "autopilot_mode" and "failsafe" in e.detail for e in tap.events[n:]), 5.0)
    # the failsafe was the autopilot's choice: the bridge waits to be told
    assert wait_for(lambda: _status(chain)["engaged"] is False, 10.0)
    n = len(tap.events)
    reply = subprocess.run([sys.executable, "-m", "panelnav.cli", "bridge", "engage", "--port", str(chain.port)],
                           capture_output=True, text=True, timeout=30, env=os.environ)
    assert reply.returncode == 0, reply.stderr
    assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states[-5:]), 15.0)
    assert _gs_alarm(chain, "link_lost") is None
    assert not chain.dead()

    # 4. the bridge stops: its lost link is an alarm, with its time, and the status says so
    chain.stop("bridge")
    assert wait_for(lambda: _gs_alarm(chain, "bridge_lost") is not None, 10.0)
    assert _gs(chain)["links"]["bridge"] == "lost"
    assert "bridge lost since" in _gs_text(chain) and "alarms: none" not in _gs_text(chain)


def _gs(chain) -> dict:
    return gs_request("status", {}, "uav1", chain.port, timeout_s=3.0)


def _gs_alarm(chain, kind: str) -> dict | None:
    return next((a for a in _gs(chain)["alarms"] if a["kind"] == kind), None)


def _gs_text(chain) -> str:
    """`panelnav gs status` as a pilot reads it."""
    reply = subprocess.run([sys.executable, "-m", "panelnav.cli", "gs", "status", "--port", str(chain.port)],
                           capture_output=True, text=True, timeout=30, env=os.environ)
    assert reply.returncode == 0, reply.stderr
    return reply.stdout


def test_the_bridge_loiters_when_the_ground_station_and_planner_die_though_mavproxy_is_connected(tmp_path):
    """Issue 14: MAVProxy on a second link of the autopilot (system 255, 1 Hz heartbeats)
    keeps its own GCS failsafe quiet, so the bridge's lost-command failsafe must act:
    LOITER within 4 s of vehicle time after the last command, an alarm, and commanding
    again by itself once a ground station and a planner are back."""
    from tests.test_mavproxy_face import Console

    bridge_udp, gcs_udp = free_udp_port(), free_udp_port()
    mavproxy = Console(f"udpin:127.0.0.1:{gcs_udp}", tmp_path)
    try:
        with face_chain([f"udpout:127.0.0.1:{bridge_udp}", f"udpout:127.0.0.1:{gcs_udp}"],
                        f"udpin:127.0.0.1:{bridge_udp}") as (chain, tap):
            _lost_commands_then_back(chain, tap, mavproxy)
    finally:
        mavproxy.close()


def _lost_commands_then_back(chain: ChainProcesses, tap: Tap, mavproxy) -> None:
    """Kill the gs and the planner, see the loiter and the alarm, bring them back."""
    mavproxy.expect(r"Detected vehicle 1:1", 60.0)
    assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states), 60.0), "the bridge never got GUIDED"
    assert bridge_request("status", "uav1", chain.port)["counters"]["reconnects"] == 0
    assert wait_for(lambda: sum(c.source == "planner" for c in tap.commands) > 20, 30.0)
    for role in ("gs", "planner"):
        os.kill(chain.procs[role].pid, 9)
        chain.procs[role].wait(10)
    last_command_t = max(c.t for c in tap.commands)

    def loitering() -> list:  # the autopilot's own report (telemetry shows modes at 1 Hz of wall time)
        return [e for e in tap.events if e.kind == "autopilot_mode" and e.detail.startswith("LOITER")
                and e.t > last_command_t]

    assert wait_for(loitering, 20.0)
    loiter_t = loitering()[0].t
    assert wait_for(lambda: any(s.mode == "LOITER" and s.t > last_command_t for s in tap.states), 20.0)
    lost = _event(tap, "command_lost")
    assert lost is not None and lost.level == "alarm"
    assert 3.0 <= loiter_t - last_command_t <= 4.0, loiter_t - last_command_t
    assert bridge_request("status", "uav1", chain.port)["command_lost"] is True
    # the chain comes back: fresh commands re-engage the bridge, the autopilot is GUIDED again
    n_states = len(tap.states)
    chain.start("planner")
    chain.start("gs")
    assert wait_for(lambda: _event(tap, "engaged") is not None, 60.0)
    assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states[n_states:]), 20.0)
    print(f"lost-command failsafe: LOITER {loiter_t - last_command_t:.2f} s of vehicle time after the last "
          "command, with MAVProxy connected")
