"""The ground station's state machine (ground_station.station), transition by
transition, on a fake clock: vehicle time is whatever the test's states say."""

from __future__ import annotations

import math

import pytest

from ground_station.station import Limits, Mode, Station, StationParams

HEADING = math.radians(30.0)


def station(cruise_airspeed_mps: float = 22.0, **params: float) -> Station:
    return Station(Limits(3.3, 16.0, 41.67), StationParams(**params), cruise_airspeed_mps)


def kinds(out) -> list[tuple[str, str]]:
    return [(e.kind, e.level) for e in out.events]


def flying(t: float = 10.0) -> Station:
    """AUTO with fresh guidance at ``t``."""
    s = station()
    s.observe(t, HEADING)
    out = s.on_guidance(t, 1.0, 2.0, 22.0)
    assert out.command is not None and s.mode is Mode.AUTO
    return s


def test_nothing_is_sent_before_the_first_state():
    s = station()
    assert s.tick().command is None
    assert s.on_guidance(0.0, 1.0, 0.0, 22.0).command is None
    out = s.takeover(heading_rad=1.0)  # the mode changes, but there is no clock to stamp a command
    assert kinds(out) == [("takeover", "warning")] and out.command is None and out.events[0].t == 0.0
    assert s.mode is Mode.MANUAL


def test_start_up_holds_heading_and_altitude_with_an_info_event_then_every_command_period():
    s = station()
    s.observe(5.0, HEADING)
    out = s.tick()
    assert s.mode is Mode.HOLD
    assert kinds(out) == [("waiting_for_planner", "info")]
    c = out.command
    assert (c.t, c.heading_rad, c.vrate_mps, c.airspeed_mps, c.source) == (5.0, HEADING, 0.0, 22.0, "hold")
    s.observe(5.09, HEADING)
    assert s.tick().command is None  # within the command period
    s.observe(5.125, HEADING + 2 * math.pi)
    out = s.tick()
    assert out.events == [] and out.command.heading_rad == pytest.approx(HEADING)  # heading wrapped to [0, 2π)
    assert s.alarms == []


def test_fresh_guidance_in_auto_is_the_command_stamped_with_the_guidance_time():
    s = station()
    s.observe(10.0, HEADING)
    out = s.on_guidance(9.5, 1.0, 2.0, 25.0)
    c = out.command
    assert out.events == [] and (c.t, c.heading_rad, c.vrate_mps, c.airspeed_mps, c.source) == (
        9.5, 1.0, 2.0, 25.0, "planner")
    assert s.mode is Mode.AUTO and s.guidance_age_s() == pytest.approx(0.5)
    s.observe(10.05, HEADING)
    assert s.tick().command is None  # AUTO sends on guidance, not on the clock


def test_guidance_out_of_range_is_dropped_counted_and_reported():
    s = station()
    s.observe(1.0, HEADING)
    for bad in ((1.0, 3.4, 22.0), (1.0, 0.0, 15.0), (1.0, 0.0, 50.0), (7.0, 0.0, 22.0), (math.nan, 0.0, 22.0)):
        out = s.on_guidance(1.0, *bad)
        assert out.command is None and kinds(out) == [("guidance_dropped", "warning")]
    assert s.dropped == 5


def test_watchdog_holds_with_an_alarm_when_guidance_is_more_than_one_second_old():
    s = flying(10.0)
    s.observe(11.0, HEADING)
    assert not s.stale() and s.tick().command is None  # exactly 1 s: still fresh
    s.observe(11.01, HEADING)
    out = s.tick()
    assert s.mode is Mode.HOLD and kinds(out) == [("planner_lost", "alarm")]
    assert out.events[0].detail == "guidance stale > 1 s: holding heading and altitude"
    assert out.command.source == "hold" and s.alarms == ["t=11.0s planner_lost: guidance stale > 1 s: holding heading "
                                                         "and altitude"]
    assert s.on_guidance(9.9, 1.0, 0.0, 22.0).command is None  # stale guidance does not end the hold
    s.observe(11.125, HEADING)
    out = s.tick()
    assert out.events == [] and out.command.source == "hold"  # one alarm, then the hold repeats


def test_fresh_guidance_ends_the_hold_with_planner_resumed():
    s = flying(10.0)
    s.observe(12.0, HEADING)
    s.tick()
    out = s.on_guidance(12.0, 1.0, 0.0, 22.0)
    assert kinds(out) == [("planner_resumed", "info")] and out.command.source == "planner"
    assert s.mode is Mode.AUTO


def test_planner_liveliness_lost_holds_at_once_and_back_when_alive_and_fresh():
    s = flying(10.0)
    s.on_liveliness("planner", False)
    s.observe(10.2, HEADING)
    assert s.on_guidance(10.2, 1.0, 0.0, 22.0).command is None  # a dead planner's guidance is not passed
    out = s.tick()
    assert kinds(out) == [("planner_lost", "alarm")]
    assert out.events[0].detail.startswith("planner liveliness lost")
    s.on_liveliness("vehicle", False)  # other roles do not matter to the watchdog
    s.on_liveliness("planner", True)
    out = s.on_guidance(10.3, 1.0, 0.0, 22.0)
    assert kinds(out) == [("planner_resumed", "info")] and out.command.source == "planner"


def test_takeover_sends_the_pilot_command_at_once_and_drops_guidance():
    s = flying(10.0)
    out = s.takeover(vrate_mps=1.0, airspeed_mps=20.0)  # no heading given: the aircraft's own
    assert s.mode is Mode.MANUAL and s.authority is Mode.MANUAL
    assert kinds(out) == [("takeover", "warning")]
    assert out.events[0].detail == "pilot has control: heading 30 deg, vrate +1.0 m/s, airspeed 20.0 m/s"
    c = out.command
    assert (c.t, c.heading_rad, c.vrate_mps, c.airspeed_mps, c.source) == (10.0, HEADING, 1.0, 20.0, "pilot")
    assert s.on_guidance(10.0, 2.0, 0.0, 22.0).command is None
    s.observe(10.125, 0.0)
    assert s.tick().command.source == "pilot"  # repeated every command period
    out = s.pilot_command(heading_rad=2.0)
    assert out.events == [] and (out.command.heading_rad, out.command.vrate_mps) == (2.0, 1.0)
    out = s.takeover()  # a second takeover keeps the pilot's heading, not the aircraft's
    assert out.command.heading_rad == 2.0


def test_pilot_commands_out_of_range_are_refused_and_change_nothing():
    s = flying(10.0)
    with pytest.raises(ValueError, match="not in MANUAL"):
        s.pilot_command(heading_rad=1.0)
    with pytest.raises(ValueError, match="out of range"):
        s.takeover(vrate_mps=99.0)
    assert s.mode is Mode.AUTO
    s.takeover()
    with pytest.raises(ValueError, match="out of range"):
        s.pilot_command(airspeed_mps=math.nan)
    assert s.pilot[2] == 22.0


def test_release_returns_to_auto_and_the_next_tick_may_send_at_once():
    s = flying(10.0)
    s.takeover()
    out = s.release()
    assert s.mode is Mode.AUTO and kinds(out) == [("release", "info")] and out.command is None
    s.observe(11.5, HEADING)  # guidance now stale: the very next tick holds, alarm and all
    out = s.tick()
    assert kinds(out) == [("planner_lost", "alarm")] and out.command.source == "hold"


def test_the_watchdogs_hold_is_remembered_through_a_takeover():
    s = flying(10.0)
    s.observe(12.0, HEADING)
    s.tick()
    s.takeover()
    assert s.holding and s.mode is Mode.MANUAL
    s.release()
    out = s.tick()
    assert out.events == [] and out.command.source == "hold"  # no second alarm
    assert kinds(s.on_guidance(12.0, 1.0, 0.0, 22.0)) == [("planner_resumed", "info")]


def test_timings_come_from_the_parameters():
    s = station(watchdog_s=2.0, command_period_s=0.5, cruise_airspeed_mps=25.0)
    s.observe(0.0, 0.0)
    s.on_guidance(0.0, 1.0, 0.0, 22.0)
    s.observe(1.5, 0.0)
    assert s.tick().command is None
    s.observe(2.01, 0.0)
    out = s.tick()
    assert out.events[0].detail.startswith("guidance stale > 2 s") and out.command.airspeed_mps == 25.0
    s.observe(2.4, 0.0)
    assert s.tick().command is None
    s.observe(2.51, 0.0)
    assert s.tick().command is not None


def test_emergency_flies_the_escape_drops_guidance_and_clears():
    s = flying(10.0)
    out = s.on_emergency(3.0, 3.3, 22.0, "climbing turn")
    assert s.mode is Mode.EMERGENCY and kinds(out) == [("emergency", "alarm")]
    assert out.command.source == "emergency" and out.command.heading_rad == 3.0
    assert s.alarms[-1] == "t=10.0s emergency: climbing turn"
    assert s.on_guidance(10.0, 1.0, 0.0, 22.0).command is None
    assert s.on_emergency(3.1, 3.3, 22.0, "climbing turn").events == []  # the same escape, updated
    s.observe(10.125, HEADING)
    assert s.tick().command.heading_rad == 3.1
    out = s.on_emergency_cleared()
    assert kinds(out) == [("emergency_cleared", "info")] and s.mode is Mode.AUTO
    assert s.on_guidance(10.125, 1.0, 0.0, 22.0).command.source == "planner"
    assert s.on_emergency_cleared().events == []


def test_the_pilot_always_wins_over_an_emergency():
    s = flying(10.0)
    s.on_emergency(3.0, 3.3, 22.0)
    out = s.takeover(heading_rad=1.0)
    assert s.mode is Mode.MANUAL and out.command.source == "pilot"
    out = s.on_emergency(3.0, 3.3, 22.0)
    assert out.command is None and out.events == [] and s.mode is Mode.MANUAL
    s.release()
    assert s.on_emergency(3.0, 3.3, 22.0).command.source == "emergency"


def test_a_mode_change_on_the_autopilot_side_overrides_an_emergency_until_engaged():
    s = flying(10.0)
    s.on_emergency(3.0, 3.3, 22.0)
    out = s.on_autopilot_event("pilot_mode_change")
    assert kinds(out) == [("emergency_overridden", "warning")] and s.mode is Mode.AUTO
    assert s.on_emergency(3.0, 3.3, 22.0).command is None
    assert s.on_autopilot_event("mode").events == []
    s.on_autopilot_event("engaged")
    assert s.on_emergency(3.0, 3.3, 22.0).command is not None


def test_an_escape_out_of_range_is_dropped():
    s = flying(10.0)
    assert s.on_emergency(3.0, 9.0, 22.0).command is None and s.dropped == 1 and s.mode is Mode.AUTO


def test_what_the_station_outputs_is_the_bus_message_addressed_and_numbered_in_order():
    from itertools import count

    from bridge.messages import Command, Event, decode, encode

    seq = count(41)
    s = Station(Limits(3.3, 16.0, 41.67), StationParams(), 22.0, vehicle="uav7", next_seq=seq.__next__)
    s.observe(5.0, HEADING)
    hold = s.tick()  # an event, then the hold
    escape = s.on_emergency(1.5, 3.3, 22.0, "climb_left: box ahead")
    sent = [*hold.events, hold.command, *escape.events, escape.command]
    assert [type(m) for m in sent] == [Event, Command, Event, Command]
    assert [m.seq for m in sent] == [41, 42, 43, 44] and {m.vehicle for m in sent} == {"uav7"}
    assert escape.command.source == "emergency"
    for m in sent:  # what a service publishes as it is: valid on the wire, emergencies included
        assert decode(encode(m), type(m)) == m
