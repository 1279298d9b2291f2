"""panelnav ground_station: between planner and autopilot, with pilot override.

- `ground_station.station`: the pure, clock-driven state machine (AUTO, HOLD,
  MANUAL, EMERGENCY; watchdog, takeover, release) with its limits and timings.
- `ground_station.service`: `panelnav gs`, the machine wired to the bus.
"""

from bridge.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    **dict.fromkeys(("Limits", "Mode", "Output", "Station", "StationParams"),
                    "ground_station.station"),
    "GroundStationService": "ground_station.service",
})
