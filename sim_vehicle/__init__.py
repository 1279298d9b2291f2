"""panelnav sim_vehicle: the simulated aircraft, its autopilot and its range finder.

- `aircraft` (parameters, dynamics, inner loops), `autopilot` (the emulator:
  heading, vertical-rate and IAS hold, lost-link loiter), `turbulence`
  (Dryden), `range_finder` (the beam fan cast against the true world, a list
  of `planner.Box`, giving a `bridge.scan.Scan`), `simulation` (all of it on one 50 Hz clock, and the
  flight monitor);
- services: `service` (`panelnav vehicle`), `sensor_service` (`panelnav
  sensor`), `mavlink_face` (the simulator behind ArduPlane's MAVLink).
"""

from bridge.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    **dict.fromkeys(("AircraftParams", "AircraftState"), "sim_vehicle.aircraft"),
    **dict.fromkeys(("AutopilotEmulator", "AutopilotMode", "Command"), "sim_vehicle.autopilot"),
    **dict.fromkeys(("RangeFinder", "SensorParams"), "sim_vehicle.range_finder"),
    **dict.fromkeys(("DT_S", "FlightMonitor", "SimulatedVehicle"), "sim_vehicle.simulation"),
    "DrydenTurbulence": "sim_vehicle.turbulence",
})
