"""Key expressions: the one place that names what crosses the bus.

Everything is per vehicle id, so several vehicles share one bus:

    panelnav/<vehicle>/state | detections | guidance | command | map | goal | events
    panelnav/<vehicle>/alive/<role>        liveliness tokens (vehicle, planner, gs, bridge, sensor)
    panelnav/<vehicle>/gs/<verb>           ground-station queryables (status, takeover, ...)
    panelnav/<vehicle>/bridge/<verb>       MAVLink-bridge queryables (status, engage)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "panelnav"
TOPICS = ("state", "detections", "guidance", "command", "map", "goal", "events")
"""What is published, one message type each (`bridge.messages`)."""
ROLES = ("vehicle", "planner", "gs", "bridge", "sensor", "recorder")
"""Who holds a session (and a liveliness token) on the bus."""
IDENTITIES = (*ROLES, "pilot")
"""Who may hold a certificate on a secured bus: every role and the ground station's CLI ("pilot")."""
GS_VERBS = {
    "status": "mode, links, last command, vehicle, alarms",
    "takeover": "pilot takes control (next command is the pilot's)",
    "pilot": "change the manual command",
    "release": "back to planner guidance",
    "ack": "acknowledge an autopilot-side mode change (its alarm ends)",
    "goal": "send a new goal to the planner",
}
"""The ground station's queryables, with what each does."""
PILOT_VERBS = ("takeover", "pilot", "release", "ack", "goal")
"""The ground-station verbs only the pilot's identity may call."""
BRIDGE_VERBS = {
    "status": "link, autopilot, mode, counters",
    "engage": "command the autopilot again after a pilot took it",
}
"""The MAVLink bridge's queryables, with what each does."""
PUBLISHERS = {"command": ("gs",), "guidance": ("planner",)}
"""Topics only these roles may publish (enforced on a secured bus)."""
_VEHICLE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_vehicle_id(vehicle: str) -> str:
    """A vehicle id is 1–64 letters, digits, '_' or '-' (no key-expression wildcards)."""
    if not isinstance(vehicle, str) or not _VEHICLE_ID.match(vehicle):
        raise ValueError(f"vehicle id must be 1-64 of [A-Za-z0-9_-], got {vehicle!r}")
    return vehicle


def key_pattern(vehicle: str, *parts: str) -> str:
    """``panelnav/<vehicle>/<parts...>`` for a vehicle id or a wildcard (``*``): the
    access-control rules of `bridge.security` match every vehicle this way."""
    return "/".join((ROOT, vehicle, *parts))


@dataclass(frozen=True)
class Keys:
    """All key expressions of one vehicle."""

    vehicle: str

    def __post_init__(self) -> None:
        check_vehicle_id(self.vehicle)

    @property
    def prefix(self) -> str:
        return key_pattern(self.vehicle)

    def topic(self, name: str) -> str:
        if name not in TOPICS:
            raise ValueError(f"unknown topic {name!r}; expected one of {TOPICS}")
        return f"{self.prefix}/{name}"

    def alive(self, role: str) -> str:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; expected one of {ROLES}")
        return f"{self.prefix}/alive/{role}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"

    def gs(self, verb: str) -> str:
        if verb not in GS_VERBS:
            raise ValueError(f"unknown ground-station verb {verb!r}; expected one of {tuple(GS_VERBS)}")
        return f"{self.prefix}/gs/{verb}"

    def bridge(self, verb: str) -> str:
        if verb not in BRIDGE_VERBS:
            raise ValueError(f"unknown bridge verb {verb!r}; expected one of {tuple(BRIDGE_VERBS)}")
        return f"{self.prefix}/bridge/{verb}"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"

    state = property(lambda self: self.topic("state"))
    detections = property(lambda self: self.topic("detections"))
    guidance = property(lambda self: self.topic("guidance"))
    command = property(lambda self: self.topic("command"))
    map = property(lambda self: self.topic("map"))
    goal = property(lambda self: self.topic("goal"))
    events = property(lambda self: self.topic("events"))
