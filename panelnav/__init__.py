"""panelnav: the command line, scenario files, and the flights built from them.

`panelnav.fly.fly` flies a scenario in one process; `panelnav.up.run_up` as
separate processes over the bus; `panelnav.scenario.load_scenario` reads and
validates a scenario and its aircraft. The layout is in docs/architecture.md.
"""

from bridge.exports import lazy_exports

__version__ = "0.1.0"

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    **dict.fromkeys(("Scenario", "load_aircraft", "load_scenario"), "panelnav.scenario"),
    "FlightResult": "panelnav.fly",  # (the function `fly` is `panelnav.fly.fly`: the module owns the name)
    **dict.fromkeys(("ConfigError", "UserError"), "panelnav.errors"),
    "run_up": "panelnav.up",
    **dict.fromkeys(("read_flight", "write_flight"), "panelnav.flight_io"),
})
