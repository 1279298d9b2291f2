"""The range-finder scan, declared once: `Scan` is its array form, as the
sensor makes it and the planner's map reads it; `bridge.messages.Detections`
is its bus form. The two convert here and nowhere else (`Scan.to_message`,
`Scan.from_message`), so a field added to one is added to the other in the
same place."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bridge.messages import Detections

__all__ = ["Scan"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scan:
    """One sweep: per hit the beam's azimuth and elevation (rad, relative to
    heading), range (m) and the hit point (ENU); the sensor pose; and the fan
    geometry (what was looked at and found empty matters to the map as much
    as the hits)."""

    t: float
    origin: FloatArray  # (3,)
    heading_rad: float
    azimuth_rad: FloatArray  # (n,)
    elevation_rad: FloatArray  # (n,)
    range_m: FloatArray  # (n,)
    points: FloatArray  # (n, 3)
    max_range_m: float
    elevation_max_rad: float
    resolution_rad: float
    elevation_min_rad: float = -math.pi / 4
    azimuth_min_rad: float = -math.pi / 6

    @property
    def count(self) -> int:
        return int(self.range_m.shape[0])

    def to_message(self, vehicle: str, seq: int) -> Detections:
        """The bus form, stamped with the scan's own time."""
        return Detections(
            vehicle=vehicle, seq=seq, t=self.t, origin_m=self.origin.tolist(), heading_rad=self.heading_rad,
            azimuth_rad=self.azimuth_rad.tolist(), elevation_rad=self.elevation_rad.tolist(),
            range_m=self.range_m.tolist(), points_m=self.points.tolist(), max_range_m=self.max_range_m,
            elevation_min_rad=self.elevation_min_rad, elevation_max_rad=self.elevation_max_rad,
            azimuth_min_rad=self.azimuth_min_rad, resolution_rad=self.resolution_rad)

    @classmethod
    def from_message(cls, m: Detections) -> Scan:
        return cls(m.t, np.array(m.origin_m, dtype=float), m.heading_rad, np.array(m.azimuth_rad, dtype=float),
                   np.array(m.elevation_rad, dtype=float), np.array(m.range_m, dtype=float),
                   np.array(m.points_m, dtype=float).reshape(-1, 3), m.max_range_m, m.elevation_max_rad,
                   m.resolution_rad, m.elevation_min_rad, m.azimuth_min_rad)
