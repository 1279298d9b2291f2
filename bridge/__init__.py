"""panelnav bridge: the bus and the MAVLink adapter, the layer everyone builds on.

- `bridge.messages`: what crosses the bus (msgspec structs, MessagePack, validated);
  `bridge.scan`: the range-finder scan's array form, converted to and from its message there only.
- `bridge.params`: the base of every parameter section (bounds declared once, checked when built).
- `bridge.keys`: topics, roles, verbs and key expressions per vehicle (the one home of each).
- `bridge.bus`: sessions from configuration, publishers, rejecting subscribers (the star topology).
- `bridge.service`: the lifecycle every process shares.
- `bridge.security`: certificates and the bus host's access rules.
- MAVLink: `mavlink_link` (URLs, opening, identity), `geodesy` (ENU ⇄ WGS-84),
  `autopilot_commands` (what each command carries), `mavlink_bridge` (the
  `panelnav bridge` process), `takeoff`.
"""

from bridge.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    **dict.fromkeys(("BoxSpec", "Command", "Detections", "Event", "Goal", "Guidance", "KnownBoxes", "Message",
                     "MessageError", "SCHEMA_VERSION", "State", "decode", "encode"), "bridge.messages"),
    **dict.fromkeys(("BRIDGE_VERBS", "GS_VERBS", "Keys", "ROLES", "TOPICS", "key_pattern"), "bridge.keys"),
    **dict.fromkeys(("DEFAULT_PORT", "BusConfig", "BusOpenError", "Publisher", "Subscriber", "open_session"),
                    "bridge.bus"),
    "Scan": "bridge.scan",
    "Service": "bridge.service",
    "LocalFrame": "bridge.geodesy",
})
