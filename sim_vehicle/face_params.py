"""The parameters the simulator's ArduPlane face models, as ArduPlane names
them, for the MAVLink parameter protocol (PARAM_REQUEST_LIST / _READ / SET).

Only parameters whose value means something in the simulation are listed:
writable ones change what the face does (take-off altitude, the airspeed
envelope its GUIDED commands are checked against, the GCS failsafe); the
aircraft's own limits are read-only here (the aircraft file owns them): a
PARAM_SET of one is answered with its unchanged value, as ArduPilot answers a
set it cannot apply.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class FaceParam:
    name: str
    get: Callable[[Any], float]
    set: Callable[[Any, float], None] | None = None  # None: read-only
    low: float = -float("inf")
    high: float = float("inf")


def _setter(attribute: str) -> Callable[[Any, float], None]:
    def set_(face: Any, value: float) -> None:
        setattr(face, attribute, value)
    return set_


PARAMETERS: tuple[FaceParam, ...] = (
    FaceParam("TKOFF_ALT", lambda f: f.takeoff_alt_m, _setter("takeoff_alt_m"), 5.0, 2000.0),
    FaceParam("AIRSPEED_MIN", lambda f: f.airspeed_min_mps, _setter("airspeed_min_mps"), 5.0, 100.0),
    FaceParam("AIRSPEED_MAX", lambda f: f.airspeed_max_mps, _setter("airspeed_max_mps"), 5.0, 100.0),
    FaceParam("AIRSPEED_CRUISE", lambda f: f.sim.params.cruise_airspeed_mps),
    FaceParam("FS_GCS_ENABL", lambda f: 1.0 if f.gcs_failsafe else 0.0,
              lambda f, v: setattr(f, "gcs_failsafe", v >= 1.0), 0.0, 2.0),
    FaceParam("ROLL_LIMIT_DEG", lambda f: f.sim.params.max_bank_deg),
    FaceParam("TECS_CLMB_MAX", lambda f: f.sim.params.vrate_limit_mps),
    FaceParam("TECS_SINK_MAX", lambda f: f.sim.params.vrate_limit_mps),
    FaceParam("SYSID_THISMAV", lambda f: 1.0),
    FaceParam("SYSID_MYGCS", lambda f: 255.0),
)
BY_NAME = {p.name: p for p in PARAMETERS}
