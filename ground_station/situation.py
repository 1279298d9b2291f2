"""What the pilot must be told (pure core): the autopilot's own mode, whether
the bridge is commanding, the link of every process, and every alarm with its
time — so that `panelnav gs status` never says "alarms: none" while something
is wrong.

`ground_station.station.Station` decides which command reaches the
autopilot; this module only keeps the picture, from the same inputs and the
events of every other process (the bridge's, the vehicle's, the planner's).
It has no I/O and two clocks, both given by the caller: vehicle time (the
``t`` of states and events, which every alarm carries) and wall time (Zenoh's
liveliness is wall-clock, and so is the start-up grace).

Alarms are *conditions*: one is active from the event that raises it until
the event that ends it (or, for an autopilot-side mode change, until the
pilot acknowledges it with `Situation.acknowledge` or the bridge is engaged
again). Every alarm raised is also kept in a log with its time, active or not.

- ``<role>_lost`` for the vehicle, the bridge and the sensor: the process's
  liveliness ended (always an alarm), until it is back. The planner's loss is
  the station's own ``planner_lost`` (its watchdog holds).
- ``<role>_never_seen`` after the start-up grace (``startup_grace_s``, wall
  time): no vehicle or bridge at all, or no planner. Until the grace has
  passed, a process that was never seen is not an alarm.
- ``pilot_mode_change``: the autopilot was switched on its side (the bridge
  stops commanding); until acknowledged or ``engaged``.
- ``command_lost``: the bridge's lost-command failsafe put the autopilot in
  its loiter; until ``engaged``.
- ``link_lost``: the bridge hears nothing from the autopilot; until
  ``link_restored``.
- ``emergency``: the planner's safety monitor flies an escape; until
  ``emergency_cleared``.
- ``planner_lost``: the station's watchdog holds; until ``planner_resumed``.
- any other event of level ``alarm`` is logged with its time (it names no
  condition that could end).
"""

from __future__ import annotations

import collections
import time
from dataclasses import asdict, dataclass
from typing import Any

from bridge.messages import Event

__all__ = ["Alarm", "Situation"]

WATCHED_LINKS = ("vehicle", "bridge", "sensor")
"""Roles whose lost liveliness is an alarm of its own (the planner's is the watchdog's)."""
ENDS: dict[str, tuple[str, ...]] = {
    "pilot_mode_change": ("engaged",),
    "command_lost": ("engaged",),
    "link_lost": ("link_restored",),
    "emergency": ("emergency_cleared",),
    "planner_lost": ("planner_resumed",),
}
"""Event-raised alarms and the events that end them."""
ACKNOWLEDGEABLE = ("pilot_mode_change",)
"""Alarms the pilot may acknowledge (the condition is known and accepted)."""


@dataclass(frozen=True)
class Alarm:
    kind: str
    detail: str
    t_s: float | None
    """Vehicle time it was raised at (None: before any state)."""
    utc: str
    """Wall-clock time it was raised at, HH:MM:SS UTC, for a pilot's log."""


def _utc(wall_epoch_s: float) -> str:
    return time.strftime("%H:%M:%S", time.gmtime(wall_epoch_s))


class Situation:
    """The ground station's picture of the chain; see the module docstring."""

    def __init__(self, startup_grace_s: float = 10.0, history: int = 50) -> None:
        self.startup_grace_s = startup_grace_s
        self.autopilot_mode: str | None = None
        self.armed: bool | None = None
        self.engaged: bool | None = None  # None: no bridge has said either
        self.now_t: float | None = None
        self.links: dict[str, dict[str, Any]] = {}
        self.active: dict[str, Alarm] = {}
        self.alarm_log: collections.deque[Alarm] = collections.deque(maxlen=history)
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=history)
        self._started_wall: float | None = None
        self._wall = 0.0

    # -- inputs -----------------------------------------------------------------
    def on_state(self, t: float, mode: str, armed: bool, wall_s: float) -> None:
        self._wall = wall_s
        self.now_t = t
        if mode and mode != self.autopilot_mode:
            if self.autopilot_mode is not None:
                self._log_event(t, "autopilot_mode", f"{self.autopilot_mode} -> {mode}", "info")
            self.autopilot_mode = mode
        self.armed = armed

    def on_event(self, ev: Event, wall_s: float) -> None:
        """Any event on the vehicle's bus, the station's own included."""
        self._wall = wall_s
        self._log_event(ev.t, ev.kind, ev.detail, ev.level)
        if ev.kind == "engaged":
            self.engaged = True
        elif ev.kind in ("pilot_mode_change", "command_lost"):
            self.engaged = False
        for alarm, enders in ENDS.items():
            if ev.kind in enders:
                self._clear(alarm)
        if ev.kind in ENDS:
            self._raise(ev.kind, ev.detail, ev.t)
        elif ev.level == "alarm":
            self.alarm_log.append(Alarm(ev.kind, ev.detail, ev.t, _utc(wall_s)))

    def on_liveliness(self, role: str, alive: bool, wall_s: float) -> None:
        self._wall = wall_s
        link = self.links.setdefault(role, {"state": "never seen", "since_utc": None})
        previous = link["state"]
        link["state"], link["since_utc"] = ("alive" if alive else "lost"), _utc(wall_s)
        if role not in WATCHED_LINKS and role != "planner":
            return
        if alive:
            self._clear(f"{role}_lost")
            self._clear(f"{role}_never_seen")
            if role in ("vehicle", "bridge"):
                self._clear("vehicle_never_seen")
            if previous == "lost":
                self._log_event(self.now_t, f"{role}_restored", "liveliness back", "info")
        elif role in WATCHED_LINKS and previous == "alive":
            self._raise(f"{role}_lost", f"the {role}'s liveliness ended", self.now_t)

    def tick(self, wall_s: float) -> None:
        """The start-up grace: after it, a process never seen is an alarm."""
        self._wall = wall_s
        if self._started_wall is None:
            self._started_wall = wall_s
        if wall_s - self._started_wall < self.startup_grace_s:
            return
        seen = {role for role, link in self.links.items() if link["state"] != "never seen"}
        grace = f"not seen in the {self.startup_grace_s:g} s after the ground station started"
        if not seen & {"vehicle", "bridge"} and "vehicle_never_seen" not in self.active:
            self._raise("vehicle_never_seen", f"no vehicle or bridge {grace}", self.now_t)
        if "planner" not in seen and "planner_never_seen" not in self.active:
            self._raise("planner_never_seen", f"planner {grace}", self.now_t)

    def acknowledge(self, kind: str | None = None) -> list[str]:
        """The pilot has seen it: clear the acknowledgeable alarms (``kind`` or
        all of them); returns what was cleared."""
        kinds = [k for k in ACKNOWLEDGEABLE if k in self.active and kind in (None, k)]
        if kind is not None and kind not in ACKNOWLEDGEABLE:
            raise ValueError(f"{kind!r} cannot be acknowledged; only {ACKNOWLEDGEABLE} (the others end when "
                             "their condition does)")
        for k in kinds:
            self._clear(k)
            self._log_event(self.now_t, "acknowledged", k, "info")
        return kinds

    # -- outputs ----------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        return {
            "autopilot": {"mode": self.autopilot_mode, "armed": self.armed, "bridge_engaged": self.engaged},
            "links": {role: link["state"] for role, link in sorted(self.links.items())},
            "links_since_utc": {role: link["since_utc"] for role, link in sorted(self.links.items())},
            "alarms": [asdict(a) for a in self.active.values()],
            "alarm_log": [asdict(a) for a in list(self.alarm_log)[-20:]],
            "events": list(self.events)[-20:],
        }

    # -- internals --------------------------------------------------------------
    def _raise(self, kind: str, detail: str, t: float | None) -> None:
        alarm = Alarm(kind, detail, None if t is None else round(t, 2), _utc(self._wall))
        if kind not in self.active:
            self.alarm_log.append(alarm)
        self.active[kind] = alarm

    def _clear(self, kind: str) -> None:
        self.active.pop(kind, None)

    def _log_event(self, t: float | None, kind: str, detail: str, level: str) -> None:
        self.events.append({"t_s": None if t is None else round(t, 2), "utc": _utc(self._wall), "kind": kind,
                            "detail": detail, "level": level})
