"""The ground station's relay logic (pure core): which reference reaches the
autopilot, and a last check before anything leaves.

AUTO passes planner guidance; MANUAL passes the pilot's command and drops
guidance. Every outgoing command is checked to be finite and in range; a bad
one is dropped and counted, never forwarded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class Mode(Enum):
    AUTO = "AUTO"
    MANUAL = "MANUAL"


@dataclass(frozen=True)
class Limits:
    vrate_limit_mps: float = 3.3
    min_airspeed_mps: float = 16.0
    max_airspeed_mps: float = 41.67


@dataclass(frozen=True)
class RelayCommand:
    heading_rad: float
    vrate_mps: float
    airspeed_mps: float
    source: str


class Relay:
    def __init__(self, limits: Limits | None = None, mode: Mode = Mode.AUTO) -> None:
        self.limits = limits or Limits()
        self.mode = mode
        self.dropped = 0
        self.pilot: RelayCommand | None = None

    def valid(self, heading_rad: float, vrate_mps: float, airspeed_mps: float) -> bool:
        lim = self.limits
        return (
            all(math.isfinite(v) for v in (heading_rad, vrate_mps, airspeed_mps))
            and 0.0 <= heading_rad < 2.0 * math.pi
            and abs(vrate_mps) <= lim.vrate_limit_mps + 1e-9
            and lim.min_airspeed_mps - 1e-9 <= airspeed_mps <= lim.max_airspeed_mps
        )

    def from_planner(self, heading_rad: float, vrate_mps: float, airspeed_mps: float) -> RelayCommand | None:
        """The command to send for a planner reference, or None (MANUAL, or invalid)."""
        if self.mode is Mode.MANUAL:
            return self.pilot
        if not self.valid(heading_rad, vrate_mps, airspeed_mps):
            self.dropped += 1
            return None
        return RelayCommand(heading_rad, vrate_mps, airspeed_mps, "planner")
