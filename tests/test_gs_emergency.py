"""The ground station shows the safety monitor's escape: an `emergency` event
from the planner is an alarm and appears in status until it clears."""

from __future__ import annotations

from bridge.bus import BusConfig
from bridge.messages import Event
from ground_station.service import GroundStationService
from ground_station.station import Limits


def _event(kind: str, t: float, detail: str = "", level: str = "alarm") -> Event:
    return Event(vehicle="uav1", seq=1, t=t, kind=kind, detail=detail, level=level)


def test_emergency_event_is_shown_in_status_and_raised_as_alarm_until_cleared():
    gs = GroundStationService(BusConfig.embedded_connector(7447), "uav1", Limits())  # never opened
    assert gs._q_status({})["emergency"] is None
    gs._on_event(_event("emergency", 12.3, "climb_left: nominal reference leaves no escape"))
    status = gs._q_status({})
    assert status["emergency"] == {"since_t_s": 12.3, "detail": "climb_left: nominal reference leaves no escape"}
    assert [(a["kind"], a["t_s"]) for a in status["alarms"]] == [("emergency", 12.3)]
    assert "climb_left" in status["alarms"][0]["detail"]
    gs._on_event(_event("emergency_cleared", 15.0, "back to the field", "info"))
    status = gs._q_status({})
    assert status["emergency"] is None and status["alarms"] == []
    assert [a["kind"] for a in status["alarm_log"]] == ["emergency"]  # it happened, with its time
    gs._on_event(_event("takeover", 16.0))  # the station's own events change nothing here
    assert gs._q_status({})["emergency"] is None
