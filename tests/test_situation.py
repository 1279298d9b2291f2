"""What the ground station tells the pilot (ground_station.situation), input by
input, on fake clocks: vehicle time from the states and events, wall time for
liveliness and the start-up grace."""

from __future__ import annotations

import pytest

from bridge.messages import Event
from ground_station.situation import Situation


def event(kind: str, t: float, level: str = "info", detail: str = "") -> Event:
    return Event(vehicle="uav1", seq=1, t=t, kind=kind, detail=detail, level=level)


def kinds(s: Situation) -> list[str]:
    return [a["kind"] for a in s.status()["alarms"]]


def test_the_autopilots_own_mode_and_its_changes_come_from_the_states():
    s = Situation()
    s.on_state(1.0, "GUIDED", True, 100.0)
    s.on_state(2.0, "LOITER", True, 101.0)
    st = s.status()
    assert st["autopilot"] == {"mode": "LOITER", "armed": True, "bridge_engaged": None}
    assert [(e["kind"], e["detail"], e["t_s"]) for e in st["events"]] == [("autopilot_mode", "GUIDED -> LOITER", 2.0)]


def test_a_lost_vehicle_or_bridge_is_an_alarm_with_its_time_until_it_is_back():
    s = Situation()
    s.on_liveliness("bridge", True, 100.0)
    s.on_state(42.5, "GUIDED", True, 100.5)
    s.on_liveliness("bridge", False, 101.0)
    (alarm,) = s.status()["alarms"]
    assert (alarm["kind"], alarm["t_s"], alarm["utc"]) == ("bridge_lost", 42.5, "00:01:41")
    assert s.status()["links"]["bridge"] == "lost" and s.status()["links_since_utc"]["bridge"] == "00:01:41"
    s.on_liveliness("bridge", True, 105.0)
    assert kinds(s) == [] and [a["kind"] for a in s.status()["alarm_log"]] == ["bridge_lost"]
    assert s.status()["events"][-1]["kind"] == "bridge_restored"


def test_a_process_never_seen_is_an_alarm_only_after_the_start_up_grace():
    s = Situation(startup_grace_s=10.0)
    s.tick(1000.0)
    s.on_liveliness("vehicle", True, 1001.0)
    s.tick(1009.9)
    assert kinds(s) == []  # the planner may still be starting
    s.tick(1010.0)
    assert kinds(s) == ["planner_never_seen"]
    s.on_liveliness("planner", True, 1012.0)
    assert kinds(s) == []
    lonely = Situation(startup_grace_s=5.0)
    lonely.tick(0.0)
    lonely.tick(5.0)
    assert sorted(kinds(lonely)) == ["planner_never_seen", "vehicle_never_seen"]
    lonely.on_liveliness("bridge", True, 6.0)  # the bridge is the autopilot side too
    assert kinds(lonely) == ["planner_never_seen"]


def test_an_autopilot_side_mode_change_is_an_alarm_until_acknowledged_or_engaged():
    s = Situation()
    s.on_event(event("engaged", 5.0), 0.0)
    assert s.status()["autopilot"]["bridge_engaged"] is True
    s.on_event(event("pilot_mode_change", 7.0, "alarm", "autopilot went GUIDED -> LOITER"), 1.0)
    assert kinds(s) == ["pilot_mode_change"] and s.status()["autopilot"]["bridge_engaged"] is False
    assert s.acknowledge() == ["pilot_mode_change"] and kinds(s) == []
    assert s.status()["autopilot"]["bridge_engaged"] is False  # acknowledged, still not commanding
    s.on_event(event("pilot_mode_change", 9.0, "alarm"), 2.0)
    s.on_event(event("engaged", 11.0), 3.0)
    assert kinds(s) == [] and s.status()["autopilot"]["bridge_engaged"] is True
    with pytest.raises(ValueError, match="cannot be acknowledged"):
        s.acknowledge("bridge_lost")


def test_conditions_end_with_the_event_that_ends_them_and_stay_in_the_log():
    s = Situation()
    for kind, t in (("command_lost", 1.0), ("link_lost", 2.0), ("emergency", 3.0), ("planner_lost", 4.0)):
        s.on_event(event(kind, t, "alarm"), t)
    assert kinds(s) == ["command_lost", "link_lost", "emergency", "planner_lost"]
    assert s.status()["autopilot"]["bridge_engaged"] is False  # the failsafe put it in its loiter
    s.on_event(event("emergency", 3.5, "alarm", "another escape"), 3.5)  # still one condition
    for ender in ("link_restored", "emergency_cleared", "planner_resumed", "engaged"):
        s.on_event(event(ender, 10.0), 10.0)
    assert kinds(s) == []
    assert [a["kind"] for a in s.status()["alarm_log"]] == ["command_lost", "link_lost", "emergency",
                                                             "planner_lost"]
    s.on_event(event("vrate_not_followed", 12.0, "alarm"), 12.0)  # an alarm with no ending condition: logged
    assert kinds(s) == [] and s.status()["alarm_log"][-1]["kind"] == "vrate_not_followed"
