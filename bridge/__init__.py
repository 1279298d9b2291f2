"""panelnav bridge: the bus (typed messages over Zenoh) and, later, the MAVLink adapter.

- `bridge.messages`: what crosses the bus (msgspec structs, MessagePack, validated).
- `bridge.keys`: key expressions per vehicle.
- `bridge.bus`: sessions from configuration, publishers, rejecting subscribers.

The processes that use it (vehicle, planner, ground station) and the MAVLink
adapter are issues 4 and 5.
"""
