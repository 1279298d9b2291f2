"""Against the real thing: PX4 SITL (v1.15, SIH airplane, real time), when
``PANELNAV_SITL_PX4`` names its ``bin/px4`` (see `tests.sitl` and the
README's "Real autopilots"). Skipped, with that reason, when none is given.

The chain is the README's recipe (`tests.sitl.recipe`). A second MAVLink
link plays the pilot's ground station: PX4's GCS link sends to
udp 127.0.0.1:14550, where this test listens. Every process is stopped by
PID; every wait is bounded.
"""

from __future__ import annotations

import math
import os
import time

import pytest
from pymavlink import mavutil

from bridge.mavlink_link import LinkSpec, open_link
from panelnav.chain import bridge_request, gs_request
from tests.conftest import SCENARIOS
from tests.netutil import wait_for
from tests.sitl import SitlChain, px4_missing

REASON = px4_missing()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")
mav = mavutil.mavlink
PX4_AUTO, PX4_RTL = 4, 5  # PX4's custom main mode AUTO and its sub mode RTL


@pytest.fixture
def px4(tmp_path):
    chain = SitlChain("px4", str(SCENARIOS / "paper-1.yaml"), tmp_path, speedup=1.0)
    gcs = open_link(LinkSpec.parse("udpin:127.0.0.1:14550"), 255, 190)
    try:
        chain.start()
        yield chain, gcs
    finally:
        gcs.close()
        chain.stop()


def _sent(chain) -> int:
    return sum(bridge_request("status", "uav1", chain.port)["counters"]["sent"].values())


def test_a_mode_change_on_the_px4_side_stops_the_bridge_within_a_second_and_is_an_alarm(px4):
    chain, gcs = px4
    tap = chain.tap
    assert tap is not None
    assert wait_for(lambda: sum(c.source == "planner" for c in tap.commands) > 20, 240.0), "never commanded"
    assert wait_for(lambda: bridge_request("status", "uav1", chain.port)["engaged"] is True, 30.0)
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0)
    assert hb is not None, "no HEARTBEAT from PX4 on its GCS link"
    n = len(tap.events)
    gcs.mav.command_long_send(hb.get_srcSystem(), hb.get_srcComponent(), mav.MAV_CMD_DO_SET_MODE, 0,
                              mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO, PX4_RTL, 0, 0, 0, 0)
    sent_wall = time.monotonic()
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, ack
    assert wait_for(lambda: any(e.kind == "pilot_mode_change" for e in tap.events[n:]), 5.0)
    stopped_wall = time.monotonic()
    event = next(e for e in tap.events[n:] if e.kind == "pilot_mode_change")
    print(f"PX4 SITL: RTL from a GCS → the bridge's pilot_mode_change {stopped_wall - sent_wall:.2f} s later "
          f"({event.detail})")
    assert event.level == "alarm" and stopped_wall - sent_wall <= 1.0
    time.sleep(0.5)  # commands already on the wire land
    before = _sent(chain)
    # for 3 s the bridge sends nothing that would undo the pilot's choice (checked as it goes: fails at the first)
    assert not wait_for(lambda: _sent(chain) != before, 3.0)
    assert wait_for(lambda: any(a["kind"] == "pilot_mode_change" for a in
                                gs_request("status", {}, "uav1", chain.port)["alarms"]), 5.0)


def test_px4_holds_when_the_ground_station_and_planner_die(px4):
    chain, _ = px4
    tap = chain.tap
    assert tap is not None
    assert wait_for(lambda: sum(c.source == "planner" for c in tap.commands) > 20, 240.0), "never commanded"
    for role in ("gs", "planner"):
        os.kill(chain.procs[role].pid, 9)
        chain.procs[role].wait(10)
    last_command_t = max(c.t for c in tap.commands)
    assert wait_for(lambda: any(e.kind == "command_lost" for e in tap.events), 15.0)
    lost = next(e for e in tap.events if e.kind == "command_lost")
    print(f"PX4 SITL: command_lost at +{lost.t - last_command_t:.2f} s of vehicle time ({lost.detail})")
    assert lost.t - last_command_t <= 4.0
    status = bridge_request("status", "uav1", chain.port)
    assert status["command_lost"] is True and status["engaged"] is False
    # held where it was: circling, not flying on (20 s straight would be 300 m and more)
    assert wait_for(lambda: tap.states[-1].t > lost.t + 25.0, 60.0)
    held = [s.position_m[:2] for s in tap.states if lost.t + 5.0 <= s.t <= lost.t + 25.0]
    span = max(math.dist(a, b) for a in held for b in held[::10])
    print(f"PX4 SITL: after command_lost, 20 s within {span:.0f} m")
    assert span < 250.0


def test_mavsdk_and_the_bridge_both_see_a_pilot_s_mode_change_from_px4_s_heartbeat(px4):
    """The issue's question: would MAVSDK (4.x, the native binding) see a pilot's mode change sooner than
    the bridge's pymavlink link? MAVSDK listens on PX4's onboard payload link (udp 14030), the bridge is on
    its offboard link (14540), a GCS on the GCS link switches RTL / Hold five times each; the latencies
    from the GCS's command to each one's notice are printed (the README's "MAVSDK or pymavlink" table).
    MAVSDK learns the mode from PX4's 1 Hz HEARTBEAT, the bridge also from the CURRENT_MODE it asks at
    10 Hz; each must notice every change within 1.5 s."""
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK not installed: pip install -e '.[mavsdk]'")
    from mavsdk.plugins.telemetry import Telemetry

    chain, gcs = px4
    tap = chain.tap
    assert tap is not None
    assert wait_for(lambda: sum(c.source == "planner" for c in tap.commands) > 20, 240.0), "never commanded"
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.COMPANION_COMPUTER))
    try:
        assert sdk.add_any_connection("udpin://0.0.0.0:14030") == mavsdk.ConnectionResult.SUCCESS
        system = sdk.first_autopilot(15.0)
        assert system is not None, "MAVSDK found no autopilot on PX4's onboard payload link"
        modes: list[tuple[float, str]] = []
        telemetry = Telemetry(system)  # kept: the plugin unsubscribes when it is collected
        telemetry.subscribe_flight_mode(lambda mode, _: modes.append((time.monotonic(), mode.name)))
        assert wait_for(lambda: bool(modes), 10.0), "no flight mode from MAVSDK"
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0)
        assert hb is not None
        sdk_s, bridge_s = [], []
        for k, (sub_mode, name) in enumerate([(PX4_RTL, "RETURN_TO_LAUNCH"), (3, "HOLD")] * 5):  # AUTO.RTL, .LOITER
            n_events, n_modes = len(tap.events), len(modes)
            sent = time.monotonic()
            gcs.mav.command_long_send(hb.get_srcSystem(), hb.get_srcComponent(), mav.MAV_CMD_DO_SET_MODE, 0,
                                      mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO, sub_mode, 0, 0, 0, 0)
            assert wait_for(lambda name=name, n=n_modes: any(m == name for _, m in modes[n:]), 1.5), \
                f"MAVSDK missed {name}"
            sdk_s.append(next(t for t, m in modes[n_modes:] if m == name) - sent)
            if name == "RETURN_TO_LAUNCH":  # the bridge's event for a change away from its own mode
                assert wait_for(lambda n=n_events: any(e.kind in ("mode", "pilot_mode_change")
                                                       for e in tap.events[n:]), 1.5), "the bridge missed RTL"
                bridge_s.append(time.monotonic() - sent)
            time.sleep(1.7 + 0.13 * k)  # spaces the commands (no wait on a condition): a new heartbeat phase each
        print(f"PX4 SITL, pilot's mode change noticed after (s): MAVSDK {[round(s, 3) for s in sdk_s]}, "
              f"bridge (RTL) {[round(s, 3) for s in bridge_s]}")
    finally:
        sdk.destroy()
