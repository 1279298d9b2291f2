"""The MAVLink adapter's pure parts and the simulator's ArduPlane face, in
one process: URLs, the local frame, what each command carries, the altitude
ramp against autopilots it does not know, and the face's ArduPlane rules."""

from __future__ import annotations

import itertools
import math
import socket
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import development

from bridge.autopilot_commands import (
    AltitudeRamp,
    RateCheck,
    change_altitude,
    change_heading,
    change_speed,
    heading_degrees,
    px4_moves_hold_point,
    reposition_ahead,
)
from bridge.geodesy import DEFAULT_HOME, LocalFrame
from bridge.mavlink_link import LinkError, LinkSpec, open_link
from panelnav.fly import simulated_vehicle
from panelnav.scenario import load_scenario
from sim_vehicle.mavlink_face import MODES, ArduPlaneFace
from sim_vehicle.simulation import DT_S
from tests.conftest import SCENARIOS
from tests.netutil import free_udp_port

mav = mavutil.mavlink


@pytest.mark.parametrize(("url", "device", "serial"), [
    ("udpin:0.0.0.0:14550", "udpin:0.0.0.0:14550", False),
    ("udpout:127.0.0.1:14551", "udpout:127.0.0.1:14551", False),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", False),
    ("udpin://127.0.0.1:14540", "udpin:127.0.0.1:14540", False),
])
def test_network_urls_become_pymavlink_devices(url, device, serial):
    spec = LinkSpec.parse(url)
    assert (spec.device, spec.serial) == (device, serial)


def test_serial_urls_name_an_existing_device_and_a_baud_rate(tmp_path):
    dev = tmp_path / "ttyFAKE"
    dev.write_text("")
    assert LinkSpec.parse(f"serial:{dev}:921600") == LinkSpec(str(dev), 921600, serial=True)
    assert LinkSpec.parse(str(dev)).baud == 57600


@pytest.mark.parametrize(("url", "says"), [
    ("serial:/dev/does-not-exist:57600", "does not exist"),
    ("udpin:127.0.0.1:70000", "outside 1-65535"),
    ("udpin:127.0.0.1:port", "not a number"),
    ("tcp:5760", "expected tcp:HOST:PORT"),
    ("carrier-pigeon:1", "unknown link"),
    ("serial:/dev/null:fast", "not a whole number"),
])
def test_bad_urls_are_one_clear_sentence(url, says):
    with pytest.raises(LinkError, match=says):
        LinkSpec.parse(url)


def test_local_frame_round_trips_and_matches_the_meridian_arc():
    frame = LocalFrame(*DEFAULT_HOME)
    for enu in [(0.0, 0.0, 0.0), (1234.5, -2345.6, 300.0), (-3000.0, 3000.0, 1000.0)]:
        back = frame.to_enu(*frame.to_geodetic(*enu))
        assert back == pytest.approx(enu, abs=1e-6)
    # independent route: 1 km north along the meridian is 1000 / M radians of
    # latitude, M the WGS-84 meridional radius of curvature at home
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(frame.lat_deg)
    m = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    lat, lon, _ = frame.to_geodetic(0.0, 1000.0, 0.0)
    assert lat - frame.lat_deg == pytest.approx(math.degrees(1000.0 / m), rel=1e-4)
    assert lon == pytest.approx(frame.lon_deg, abs=1e-9)


def test_home_parses_and_refuses_nonsense():
    assert LocalFrame.parse("47.1,8.5,400") == LocalFrame(47.1, 8.5, 400.0)
    for bad in ("47.1,8.5", "north,8.5,400", "95,8.5,400", "47,200,400", "47,8,nan"):
        with pytest.raises(ValueError):
            LocalFrame.parse(bad)


def test_heading_is_sent_in_degrees_below_360_with_the_bank_limit_as_lateral_acceleration():
    assert heading_degrees(2 * math.pi - 1e-15) < 360.0
    assert heading_degrees(-math.pi / 2) == pytest.approx(270.0)
    c = change_heading(math.radians(90.0), math.radians(30.0))
    assert c.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING and c.param1 == 1.0
    assert c.param2 == pytest.approx(90.0) and c.param3 == pytest.approx(9.80665 * math.tan(math.radians(30.0)))
    speed = change_speed(24.0)
    assert (speed.param1, speed.param2) == (0.0, 24.0)


def test_altitude_targets_are_never_zero_or_in_the_ground():
    assert change_altitude(0.0).z == 5.0
    assert change_altitude(-40.0).z == 5.0
    c = change_altitude(250.0)
    assert c.z == 250.0 and c.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT


def _climb_rate(tau_s: float, anchored: bool) -> float:
    """Rate reached by an altitude loop the ramp does not know (first order,
    time constant tau, climb limit 5 m/s), targets re-sent at 4 Hz for a
    2 m/s command: the mean rate over the last 20 of 60 s."""
    ramp, alt, target, t, dt = AltitudeRamp(lookahead_s=2.0), 100.0, 100.0, 0.0, 0.01
    history = []
    for k in range(6000):
        if k % 25 == 0:
            target = alt + 2.0 * 2.0 if anchored else ramp.target(t, alt, 2.0)
        alt += max(-5.0, min(5.0, (target - alt) / tau_s)) * dt
        t += dt
        history.append(alt)
    return (history[-1] - history[-2001]) / 20.0


def test_the_ramp_gives_the_commanded_rate_whatever_the_autopilots_altitude_gain():
    ramped = [_climb_rate(tau, anchored=False) for tau in (1.0, 2.0, 5.0)]
    assert ramped == pytest.approx([2.0, 2.0, 2.0], rel=0.02)
    # anchoring each target on the current altitude makes the rate the autopilot's business
    anchored = [_climb_rate(tau, anchored=True) for tau in (1.0, 2.0, 5.0)]
    assert max(anchored) - min(anchored) > 1.0


def test_rate_check_reports_a_rate_that_is_not_followed_once():
    check = RateCheck(window_s=4.0)
    verdicts = [check.add(0.1 * k, 100.0, 2.0) for k in range(80)]  # commanded 2 m/s, not climbing
    assert verdicts.count(True) == 1 and verdicts.count(False) == 0
    verdicts = [check.add(8.0 + 0.1 * k, 100.0 + 2.0 * 0.1 * k, 2.0) for k in range(80)]
    assert verdicts.count(False) == 1


# -- the face ------------------------------------------------------------------

class FaceRig:
    """The face on udpin, a ground station on udpout, both in this process."""

    def __init__(self) -> None:
        sc = load_scenario(SCENARIOS / "paper-1.yaml")
        self.sim = simulated_vehicle(sc, 0)
        port = free_udp_port()
        self.face = ArduPlaneFace(self.sim, [open_link(LinkSpec.parse(f"udpin:127.0.0.1:{port}"), 1, 1)],
                                  LocalFrame(*DEFAULT_HOME))
        self.gcs = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{port}"), 255, 190)
        self.port = port
        self.gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        self.pump(0.2)

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.face.poll()
            time.sleep(0.005)

    def ack(self, send, command: int, timeout_s: float = 3.0) -> int:
        send()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.face.poll()
            msg = self.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.02)
            if msg is not None and msg.command == command:
                return int(msg.result)
        raise AssertionError(f"no COMMAND_ACK for {command} within {timeout_s} s")

    def command_int(self, command: int, p1=0.0, p2=0.0, p3=0.0, z=0.0, frame=mav.MAV_FRAME_GLOBAL) -> int:
        return self.ack(lambda: self.gcs.mav.command_int_send(1, 1, frame, command, 0, 0, p1, p2, p3, 0, 0, 0, z),
                        command)

    def set_mode(self, name: str) -> int:
        return self.ack(lambda: self.gcs.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES[name]),
                        mav.MAVLINK_MSG_ID_SET_MODE)

    def close(self) -> None:
        self.gcs.close()
        for link in self.face.links:
            link.close()


@pytest.fixture
def rig():
    r = FaceRig()
    try:
        yield r
    finally:
        r.close()


def test_face_refuses_guided_commands_outside_guided_and_bad_values_inside(rig):
    heading = mav.MAV_CMD_GUIDED_CHANGE_HEADING
    assert rig.command_int(heading, 1, 90.0, 5.0) == mav.MAV_RESULT_FAILED  # CRUISE
    assert rig.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED and rig.face.mode == MODES["GUIDED"]
    assert rig.command_int(heading, 1, 360.0, 5.0) == mav.MAV_RESULT_DENIED
    assert rig.command_int(heading, 7, 90.0, 5.0) == mav.MAV_RESULT_DENIED
    assert rig.command_int(heading, 1, 90.0, 5.0) == mav.MAV_RESULT_ACCEPTED
    assert rig.face.guided.heading_rad == pytest.approx(math.pi / 2)
    altitude = mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert rig.command_int(altitude, z=0.0, frame=rel) == mav.MAV_RESULT_DENIED
    assert rig.command_int(altitude, z=-1.0, frame=rel) == mav.MAV_RESULT_DENIED
    assert rig.command_int(altitude, z=200.0, frame=mav.MAV_FRAME_LOCAL_NED) == mav.MAV_RESULT_DENIED
    assert rig.command_int(altitude, z=250.0, frame=rel) == mav.MAV_RESULT_ACCEPTED
    assert rig.face.guided.altitude_m == 250.0
    speed = mav.MAV_CMD_GUIDED_CHANGE_SPEED
    assert rig.command_int(speed, 1, 24.0) == mav.MAV_RESULT_DENIED  # ground speed: not supported
    assert rig.command_int(speed, 0, rig.face.airspeed_max_mps + 1.0) == mav.MAV_RESULT_DENIED
    assert rig.command_int(speed, 0, 24.0) == mav.MAV_RESULT_ACCEPTED
    # a mode change clears the guided targets
    assert rig.set_mode("LOITER") == mav.MAV_RESULT_ACCEPTED
    assert rig.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    assert rig.face.guided.heading_rad is None and rig.face.guided.altitude_m is None


def test_face_with_zero_lateral_acceleration_hardly_turns(rig):
    assert rig.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    start = rig.sim.state.heading_rad

    def turn_for(seconds: float) -> float:
        for _ in range(round(seconds / DT_S)):
            rig.sim.submit(rig.face.command(DT_S))
            rig.sim.step()
        return abs((rig.sim.state.heading_rad - start + math.pi) % (2 * math.pi) - math.pi)

    target = (math.degrees(start) + 90.0) % 360.0
    assert rig.command_int(mav.MAV_CMD_GUIDED_CHANGE_HEADING, 1, target, 0.0) == mav.MAV_RESULT_ACCEPTED
    assert math.degrees(turn_for(10.0)) < 2.0
    assert rig.command_int(mav.MAV_CMD_GUIDED_CHANGE_HEADING, 1, target, 9.80665 * math.tan(math.radians(30))
                           ) == mav.MAV_RESULT_ACCEPTED
    assert math.degrees(turn_for(20.0)) == pytest.approx(90.0, abs=3.0)


def test_face_climbs_at_once_to_an_altitude_target_with_param3_zero_and_crawls_with_a_slew_rate(rig):
    """ArduPlane V4.7.0-dev on SITL: param3 > 0 re-slews from the current altitude every loop."""
    assert rig.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT

    def climb_for(seconds: float) -> float:
        start = float(rig.sim.state.position[2])
        for _ in range(round(seconds / DT_S)):
            rig.sim.submit(rig.face.command(DT_S))
            rig.sim.step()
        return float(rig.sim.state.position[2]) - start

    up = float(rig.sim.state.position[2])
    assert rig.command_int(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, p3=3.3, z=up + 200.0, frame=rel) == 0
    assert climb_for(20.0) < 5.0  # crawls: the bridge must not send a slew rate
    up = float(rig.sim.state.position[2])
    assert rig.command_int(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, p3=0.0, z=up + 200.0, frame=rel) == 0
    assert climb_for(20.0) > 0.8 * rig.sim.params.vrate_limit_mps * 20.0 - 10.0


def test_px4_s_unsupported_answer_to_a_reposition_without_the_mode_flag_is_expected_not_a_refusal():
    """PX4 1.15's Commander answers every flag-less DO_REPOSITION UNSUPPORTED while its
    Navigator moves the Hold point: only those are classed so; the one that asks for the
    mode switch, and every other command, keep UNSUPPORTED as a refusal."""
    assert px4_moves_hold_point(reposition_ahead(39.0, -9.0, 200.0, change_mode=False))
    assert not px4_moves_hold_point(reposition_ahead(39.0, -9.0, 200.0, change_mode=True))
    assert not px4_moves_hold_point(change_speed(22.0))
    assert not px4_moves_hold_point(change_heading(1.0, math.radians(30.0)))


def test_the_bridge_asks_for_altitude_targets_without_a_slew_rate():
    assert change_altitude(300.0).param3 == 0.0


def test_face_streams_at_requested_rates_and_counts_garbage(rig):
    assert rig.ack(lambda: rig.gcs.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                         mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50000, 0, 0, 0, 0, 0),
                   mav.MAV_CMD_SET_MESSAGE_INTERVAL) == mav.MAV_RESULT_ACCEPTED
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\xfd\x09garbage-that-is-not-mavlink" * 20, ("127.0.0.1", rig.port))
    got = 0
    for _ in range(round(2.0 / DT_S)):  # two seconds of vehicle time
        rig.face.poll()
        rig.sim.step()
        rig.face.send_due()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        msg = rig.gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.05)
        if msg is None:
            break
        got += 1
    assert 38 <= got <= 42  # 20 Hz for 2 s
    assert rig.face.counters.bad_frames > 0
    assert rig.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED  # still answering


def test_takeoff_sets_tkoff_alt_arms_and_waits_for_the_altitude(rig):
    """The bridge's --takeoff sequence, each step acknowledged, against the face."""
    import threading

    from bridge.mavlink_link import Identity
    from bridge.takeoff import takeoff

    stop = threading.Event()

    def autopilot() -> None:  # the vehicle process's loop, in a thread: poll, fly, stream
        deadline = time.monotonic() + 60.0
        while not stop.is_set() and time.monotonic() < deadline:
            rig.face.poll()
            if rig.face.mode != MODES["CRUISE"]:
                rig.sim.submit(rig.face.command(DT_S))
                rig.sim.step()
            rig.face.send_due(clock=None if rig.face.mode != MODES["CRUISE"] else time.monotonic())
            time.sleep(0.0005)

    worker = threading.Thread(target=autopilot, daemon=True)
    worker.start()
    plane = Identity(1, 1, "ardupilot", True, mav.MAV_TYPE_FIXED_WING)
    try:
        # not armable for the first 2 s (pre-arm checks): refusals are retried, not fatal
        rig.face.armed = False
        rig.face.prearm_until = time.monotonic() + 2.0
        start_alt = float(rig.sim.state.position[2])
        takeoff(rig.gcs, plane, start_alt + 40.0, timeout_s=50.0, retry_s=0.5)
        assert rig.face.takeoff_alt_m == start_alt + 40.0 and rig.face.armed
        assert rig.sim.state.position[2] >= start_alt + 35.0
        # never armable: a bounded wait, and the error quotes the autopilot's reason
        rig.face.armed = False
        rig.face.prearm_until = math.inf
        began = time.monotonic()
        with pytest.raises(LinkError, match=r"arming refused .*PreArm: GPS 1: Bad fix"):
            takeoff(rig.gcs, plane, start_alt + 40.0, armable_timeout_s=2.0, retry_s=0.5)
        assert time.monotonic() - began < 10.0
    finally:
        stop.set()
        worker.join(5.0)
    with pytest.raises(LinkError, match="10-2000 m"):
        takeoff(rig.gcs, plane, 3.0)


def test_face_refuses_to_disarm_in_flight_unless_forced(rig):
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM
    disarm = lambda p2: rig.ack(lambda: rig.gcs.mav.command_long_send(1, 1, arm, 0, 0, p2, 0, 0, 0, 0, 0), arm)  # noqa: E731
    assert rig.face.flying
    assert disarm(0) == mav.MAV_RESULT_FAILED and rig.face.armed
    assert disarm(21196) == mav.MAV_RESULT_ACCEPTED and not rig.face.armed


def test_the_bridge_refuses_a_vehicle_that_is_not_a_fixed_wing_and_waits_a_bounded_time():
    from bridge.mavlink_bridge import BridgeParams, connect

    port = free_udp_port()
    quad = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{port}"), 1, 1)
    params = BridgeParams(LocalFrame(*DEFAULT_HOME), heartbeat_timeout_s=3.0)
    import threading

    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.2):
            quad.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)

    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    try:
        with pytest.raises(LinkError, match="not a fixed wing"):
            connect(LinkSpec.parse(f"udpin:127.0.0.1:{port}"), params)
    finally:
        stop.set()
        beater.join(2.0)
        quad.close()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="no autopilot HEARTBEAT"):
        connect(LinkSpec.parse(f"udpin:127.0.0.1:{free_udp_port()}"),
                BridgeParams(LocalFrame(*DEFAULT_HOME), heartbeat_timeout_s=1.0))
    assert time.monotonic() - t0 < 3.0


def test_signing_keys_load_from_hex_or_passphrase_and_refuse_bad_files(tmp_path):
    import hashlib

    from bridge.mavlink_link import load_signing_key

    (tmp_path / "hex").write_text("ab" * 32 + "\n")
    (tmp_path / "phrase").write_text("correct horse battery staple\n")
    (tmp_path / "empty").write_text("  \n")
    assert load_signing_key(str(tmp_path / "hex")) == bytes.fromhex("ab" * 32)
    assert load_signing_key(str(tmp_path / "phrase")) == hashlib.sha256(b"correct horse battery staple").digest()
    for bad, says in (("empty", "empty"), ("missing", "cannot read")):
        with pytest.raises(LinkError, match=says):
            load_signing_key(str(tmp_path / bad))


def _signed_rig(face_key: bytes, gcs_key: bytes | None) -> FaceRig:
    rig = FaceRig.__new__(FaceRig)
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    rig.sim = simulated_vehicle(sc, 0)
    rig.port = free_udp_port()
    rig.face = ArduPlaneFace(rig.sim, [open_link(LinkSpec.parse(f"udpin:127.0.0.1:{rig.port}"), 1, 1, face_key)],
                             LocalFrame(*DEFAULT_HOME))
    rig.gcs = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{rig.port}"), 255, 190, gcs_key)
    rig.gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
    rig.pump(0.2)
    return rig


@pytest.mark.parametrize("gcs_key", [None, bytes(32)], ids=["unsigned", "wrong key"])
def test_a_signing_face_rejects_and_counts_unsigned_or_wrongly_signed_commands(gcs_key):
    key = bytes(range(32))
    good = _signed_rig(key, key)
    try:
        assert good.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
        assert good.face.counters.signature_rejects == 0
    finally:
        good.close()
    bad = _signed_rig(key, gcs_key)
    try:
        with pytest.raises(AssertionError, match="no COMMAND_ACK"):
            bad.ack(lambda: bad.gcs.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES["GUIDED"]),
                    mav.MAVLINK_MSG_ID_SET_MODE, timeout_s=1.0)
        assert bad.face.mode == MODES["CRUISE"]
        assert bad.face.counters.signature_rejects >= 2  # its heartbeat and the SET_MODE
    finally:
        bad.close()


def test_a_signing_bridge_link_ignores_an_unsigned_autopilot_and_counts_it():
    from bridge.mavlink_link import signature_rejects, wait_heartbeat

    port = free_udp_port()
    autopilot = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{port}"), 1, 1)  # not signing
    bridge_side = open_link(LinkSpec.parse(f"udpin:127.0.0.1:{port}"), 255, 191, bytes(range(32)))
    try:
        for _ in range(5):
            autopilot.mav.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        with pytest.raises(LinkError, match="no autopilot HEARTBEAT"):
            wait_heartbeat(bridge_side, 1.0)
        assert signature_rejects(bridge_side) >= 5
    finally:
        autopilot.close()
        bridge_side.close()


def test_face_stream_rates_are_per_link_so_a_gcs_asking_4_hz_does_not_slow_the_bridge():
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    sim = simulated_vehicle(sc, 0)
    ports = [free_udp_port(), free_udp_port()]
    face = ArduPlaneFace(sim, [open_link(LinkSpec.parse(f"udpin:127.0.0.1:{p}"), 1, 1) for p in ports],
                         LocalFrame(*DEFAULT_HOME))
    gcs, bridge = (open_link(LinkSpec.parse(f"udpout:127.0.0.1:{p}"), s, 190) for p, s in zip(ports, (255, 1),
                                                                                               strict=True))
    try:
        for link in (gcs, bridge):
            link.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)  # MAVProxy's streamrate
        bridge.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50000, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            face.poll()
            time.sleep(0.01)
        for _ in range(round(2.0 / DT_S)):  # two seconds of vehicle time
            face.poll()
            sim.step()
            face.send_due()

        def positions(link) -> int:
            n, until = 0, time.monotonic() + 2.0
            while time.monotonic() < until:
                msg = link.recv_match(blocking=True, timeout=0.05)
                if msg is None:
                    break
                n += msg.get_type() == "GLOBAL_POSITION_INT"
            return n

        assert 7 <= positions(gcs) <= 9  # 4 Hz
        assert 38 <= positions(bridge) <= 42  # 20 Hz
        # and the identity a GCS asks for at connection
        bridge.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                     0, 0, 0, 0, 0, 0)
        version = None
        until = time.monotonic() + 3.0
        while version is None and time.monotonic() < until:
            face.poll()
            version = bridge.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=0.05)
        assert version is not None and version.flight_sw_version >> 24 == 4
    finally:
        for link in (gcs, bridge, *face.links):
            link.close()


def test_the_bridge_sees_a_px4_mode_change_in_current_mode_without_waiting_for_a_heartbeat():
    """PX4's HEARTBEAT is fixed at 1 Hz; its CURRENT_MODE, asked at 10 Hz, is sent on every change. A pilot's
    RTL must stop the bridge from the CURRENT_MODE alone (here no HEARTBEAT after the first says so)."""
    from bridge.bus import BusConfig
    from bridge.mavlink_bridge import CURRENT_MODE_HZ, PX4_HOLD, BridgeParams, BridgeService
    from bridge.mavlink_link import MSG_ID_CURRENT_MODE

    mission, rtl = (4 << 16) | (4 << 24), (4 << 16) | (5 << 24)  # PX4 AUTO.MISSION, AUTO.RTL
    port = free_udp_port()
    px4 = open_link(LinkSpec.parse(f"udpout:127.0.0.1:{port}"), 1, 1)
    link = open_link(LinkSpec.parse(f"udpin:127.0.0.1:{port}"), 1, mav.MAV_COMP_ID_ONBOARD_COMPUTER)
    bus = BusConfig(connect=("tcp/127.0.0.1:7447",))  # never opened: the test hands the bridge each frame
    svc = BridgeService(bus, "uav1", LinkSpec.parse(f"udpin:127.0.0.1:{port}"), BridgeParams(LocalFrame(*DEFAULT_HOME)),
                        link=link)
    events: list[tuple[str, str]] = []
    svc._event = lambda kind, detail, level="info": events.append((kind, level))  # no bus in this test

    def deliver(send) -> None:
        send()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            msg = link.recv_match(blocking=True, timeout=0.1)
            if msg is not None:
                svc._handle(msg)
                return
        raise AssertionError("nothing arrived")

    try:
        armed = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        deliver(lambda: px4.mav.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4, armed, mission,
                                               mav.MAV_STATE_ACTIVE))
        assert svc.identity is not None and svc.identity.autopilot == "px4"
        asked = {}
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and MSG_ID_CURRENT_MODE not in asked:
            m = px4.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if m is not None and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                asked[round(m.param1)] = m.param2
        assert asked.get(MSG_ID_CURRENT_MODE) == pytest.approx(1e6 / CURRENT_MODE_HZ)

        def current_mode(custom: int):
            return lambda: px4.mav.send(development.MAVLink_current_mode_message(0, custom, custom))

        deliver(current_mode(PX4_HOLD))  # the bridge's own mode: it is in control
        assert svc.mode == PX4_HOLD and svc.engaged
        deliver(current_mode(rtl))  # a pilot's RTL, before PX4's next HEARTBEAT
        assert svc.mode == rtl and not svc.engaged
        assert ("pilot_mode_change", "alarm") in events
    finally:
        px4.close()
        link.close()


def _bridge_for_rate_check():
    from bridge.bus import BusConfig
    from bridge.mavlink_bridge import BridgeParams, BridgeService
    from bridge.mavlink_link import Identity

    bridge = BridgeService(BusConfig.embedded_connector(free_udp_port()), "uav1", LinkSpec.parse("udpin:127.0.0.1:1"),
                           BridgeParams(LocalFrame(*DEFAULT_HOME)), identity=Identity(1, 1, "ardupilot", True, 1))
    bridge.connected = True
    asked: list[float] = []
    bridge._request_streams = lambda: asked.append(1.0)  # type: ignore[method-assign]
    return bridge, asked


def test_a_position_stream_slower_than_asked_is_asked_for_again_a_bounded_number_of_times():
    from bridge.mavlink_bridge import STREAM_CHECK_S, STREAM_RETRIES

    bridge, asked = _bridge_for_rate_check()
    t = 0.0
    while t < STREAM_CHECK_S * (STREAM_RETRIES + 5):  # 4 Hz on the autopilot's clock: its default, not the 20 asked
        bridge._check_stream_rate(t)
        t += 0.25
    assert len(asked) == STREAM_RETRIES == bridge.counters.stream_requests  # each window once, then no more


def test_a_position_stream_at_the_rate_asked_is_not_asked_for_again():
    from bridge.mavlink_bridge import STREAM_CHECK_S

    bridge, asked = _bridge_for_rate_check()
    t = 0.0
    while t < STREAM_CHECK_S * 10:
        bridge._check_stream_rate(t)
        t += 0.05
    assert asked == [] and bridge.counters.stream_requests == 0


class _Wire:
    """A link's `mav` that keeps what the bridge sends (no socket: the test plays
    the autopilot, answering or not)."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, int, float]] = []  # (wall, command, param) of each COMMAND_INT
        self.clock = 0.0

    def command_int_send(self, system, component, frame, command, current, auto, p1, p2, p3, p4, x, y, z):
        self.sent.append((self.clock, command, p2 if command == mav.MAV_CMD_GUIDED_CHANGE_HEADING else z))

    def command_long_send(self, *args) -> None:
        pass


def _commanding_bridge(monkeypatch):
    """A bridge in control of an ArduPilot in GUIDED, on a clock the test moves."""
    import types

    import bridge.mavlink_bridge as mb
    from bridge.messages import Command, State

    bridge, _ = _bridge_for_rate_check()
    wire = _Wire()
    bridge.link = types.SimpleNamespace(mav=wire)
    monkeypatch.setattr(mb, "time", types.SimpleNamespace(monotonic=lambda: wire.clock))
    bridge.mode, bridge.engaged = mb.PLANE_GUIDED, True
    events: list[str] = []
    bridge._event = lambda kind, detail, level="info": events.append(f"{kind}: {detail}")

    def fly(until_s: float, heading_rad: float, answer) -> None:
        """The bridge's loop at 50 Hz on one clock (wall = vehicle time), the command unchanged."""
        while wire.clock < until_s - 1e-9:
            wire.clock = round(wire.clock + 0.02, 6)
            bridge._state = State(vehicle="uav1", seq=1, t=wire.clock, position_m=[0.0, 0.0, 150.0],
                                  velocity_mps=[0.0, 22.0, 0.0], heading_rad=0.0, airspeed_mps=22.0, vrate_mps=0.0,
                                  mode="GUIDED")
            bridge._command = Command(vehicle="uav1", seq=1, t=wire.clock, heading_rad=heading_rad, vrate_mps=0.0,
                                      airspeed_mps=22.0, source="planner")
            before = len(wire.sent)
            bridge._expire_acks(wire.clock)
            bridge._command_autopilot(wire.clock)
            for _, command, _ in wire.sent[before:]:
                if answer(command):
                    bridge._on_ack(types.SimpleNamespace(command=command, result=mav.MAV_RESULT_ACCEPTED))

    return wire, events, fly


def _headings(wire: _Wire) -> list[float]:
    return [w for w, command, _ in wire.sent if command == mav.MAV_CMD_GUIDED_CHANGE_HEADING]


def test_a_lost_heading_command_is_sent_again_until_acknowledged_not_five_seconds_later(monkeypatch):
    """No answer to the heading (lost one way or the other): the same heading goes
    again every `retry_s` until `ack_timeout_s` after its first sending, which
    is then reported once, with how often it went; after that only the 5 s
    refresh. Answered, it goes once."""
    from bridge.mavlink_bridge import BridgeParams

    params = BridgeParams(LocalFrame(*DEFAULT_HOME))
    wire, events, fly = _commanding_bridge(monkeypatch)
    fly(4.0, 1.0, answer=lambda command: command != mav.MAV_CMD_GUIDED_CHANGE_HEADING)
    sent = _headings(wire)
    assert sent[0] == pytest.approx(0.02)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert all(g == pytest.approx(params.retry_s, abs=0.021) for g in gaps)
    assert sent[-1] <= sent[0] + params.ack_timeout_s + 0.02 and len(sent) >= 4
    timeouts = [e for e in events if e.startswith("ack_timeout: MAV_CMD_GUIDED_CHANGE_HEADING")]
    assert timeouts == [f"ack_timeout: MAV_CMD_GUIDED_CHANGE_HEADING: no COMMAND_ACK within 1.5 s (sent {len(sent)} "
                        f"times)"]

    wire, events, fly = _commanding_bridge(monkeypatch)
    fly(4.0, 1.0, answer=lambda command: True)
    assert _headings(wire) == [pytest.approx(0.02)] and not any(e.startswith("ack_timeout") for e in events)


def test_a_retry_carries_the_latest_heading(monkeypatch):
    """Unanswered, then the heading moves by less than the 0.5° that would send it
    at once: the retry sends the new one, not the lost one."""
    wire, _, fly = _commanding_bridge(monkeypatch)
    fly(0.1, 1.0, answer=lambda command: command != mav.MAV_CMD_GUIDED_CHANGE_HEADING)
    fly(0.6, 1.0 + math.radians(0.3), answer=lambda command: True)
    values = [v for _, command, v in wire.sent if command == mav.MAV_CMD_GUIDED_CHANGE_HEADING]
    assert len(values) == 2 and values[1] == pytest.approx(math.degrees(1.0) + 0.3)
