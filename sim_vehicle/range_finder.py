"""Simulated range finder (paper Sec. 4.1, Fig. 10): a fan of beams on an
azimuth x elevation grid relative to the aircraft's heading, each returning
the nearest intersection with the scenario's true obstacles within range.

The planner sees only the returned hits, never the true map. The ground is
not an obstacle and returns nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from bridge.scan import Scan
from planner import Box
from sim_vehicle._raycast_numba import hit_points, nearest_hits

FloatArray = NDArray[np.float64]


class SensorParams(Params, frozen=True):
    """Beam fan, range and imperfections. Angles in degrees, relative to heading
    (azimuth positive to the right, elevation positive up)."""

    range_m: Annotated[float, msgspec.Meta(gt=0.0)] = 300.0
    azimuth_deg: Annotated[list[float], msgspec.Meta(min_length=2, max_length=2)] = msgspec.field(
        default_factory=lambda: [-30.0, 30.0])
    elevation_deg: Annotated[list[float], msgspec.Meta(min_length=2, max_length=2)] = msgspec.field(
        default_factory=lambda: [-45.0, 45.0])
    resolution_deg: Annotated[float, msgspec.Meta(gt=0.0, le=30.0)] = 2.0
    rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 10.0
    range_noise_m: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    dropout: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.0

    def beam_angles(self) -> tuple[FloatArray, FloatArray]:
        """Azimuth and elevation of every beam, radians, each shape (n_beams,)."""
        az = np.arange(self.azimuth_deg[0], self.azimuth_deg[1] + 1e-9, self.resolution_deg)
        el = np.arange(self.elevation_deg[0], self.elevation_deg[1] + 1e-9, self.resolution_deg)
        a, e = np.meshgrid(np.radians(az), np.radians(el), indexing="ij")
        return a.ravel(), e.ravel()


def beam_directions(heading_rad: float, azimuth: FloatArray, elevation: FloatArray) -> FloatArray:
    """Unit ENU directions (n, 3) of beams at azimuth/elevation relative to heading."""
    bearing = heading_rad + azimuth
    ce = np.cos(elevation)
    return np.column_stack((ce * np.sin(bearing), ce * np.cos(bearing), np.sin(elevation)))


def ray_box_distances(origin: FloatArray, directions: FloatArray, boxes: Sequence[Box]) -> FloatArray:
    """Entry distance of each ray into each box (slab method), inf if missed,
    shape (n_rays, n_boxes). A ray starting inside a box reports 0."""
    n = directions.shape[0]
    if not boxes:
        return np.full((n, 0), np.inf)
    centre = np.array([[b.center[0], b.center[1]] for b in boxes])
    yaw = np.radians([b.yaw_deg for b in boxes])
    half = np.array([[b.size[0] / 2, b.size[1] / 2] for b in boxes])
    height = np.array([b.height for b in boxes])
    c, s = np.cos(yaw), np.sin(yaw)
    # origin and directions in each box frame (x along length, y along width)
    oe, on = origin[0] - centre[:, 0], origin[1] - centre[:, 1]
    ox, oy = c * oe + s * on, -s * oe + c * on  # (m,)
    dx = directions[:, :1] * c + directions[:, 1:2] * s  # (n, m)
    dy = -directions[:, :1] * s + directions[:, 1:2] * c
    dz = np.broadcast_to(directions[:, 2:3], dx.shape)
    lo = np.stack((-half[:, 0] - ox, -half[:, 1] - oy, -np.full_like(ox, origin[2])))  # (3, m)
    hi = np.stack((half[:, 0] - ox, half[:, 1] - oy, height - origin[2]))
    t_near = np.zeros(dx.shape)
    t_far = np.full(dx.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, d in enumerate((dx, dy, dz)):
            inv = 1.0 / d
            t1, t2 = lo[axis] * inv, hi[axis] * inv
            tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
            parallel = d == 0.0
            outside = parallel & ((lo[axis] > 0.0) | (hi[axis] < 0.0))
            tmin = np.where(parallel, -np.inf, tmin)
            tmax = np.where(parallel, np.inf, tmax)
            tmax = np.where(outside, -np.inf, tmax)
            t_near = np.maximum(t_near, tmin)
            t_far = np.minimum(t_far, tmax)
    return np.where(t_near <= t_far, t_near, np.inf)


class RangeFinder:
    """Scans the true obstacles from a pose. Seeded noise and dropout."""

    def __init__(self, params: SensorParams, boxes: Sequence[Box], seed: int = 0) -> None:
        self.params = params
        self.boxes = list(boxes)
        self._az, self._el = params.beam_angles()
        self._rng = np.random.default_rng(seed)
        self._centres = np.array([[b.center[0], b.center[1]] for b in self.boxes]).reshape(-1, 2)
        self._radii = np.array([0.5 * math.hypot(*b.size) for b in self.boxes])
        yaw = np.radians([b.yaw_deg for b in self.boxes])
        self._cos_yaw, self._sin_yaw = np.cos(yaw), np.sin(yaw)
        self._half = np.array([[b.size[0] / 2, b.size[1] / 2] for b in self.boxes]).reshape(-1, 2)
        self._height = np.array([b.height for b in self.boxes], dtype=float)
        self._cos_el, self._sin_el = np.cos(self._el), np.sin(self._el)

    def scan(self, t: float, origin: FloatArray, heading_rad: float) -> Scan:
        p = self.params
        origin = np.asarray(origin, dtype=float)
        # only boxes whose footprint circle comes within range can return anything
        near = np.hypot(*(self._centres - origin[:2]).T) <= p.range_m + self._radii
        directions, nearest = nearest_hits(origin, float(heading_rad), self._az, self._cos_el, self._sin_el,
                                           self._centres[near], self._cos_yaw[near], self._sin_yaw[near],
                                           self._half[near], self._height[near])
        hit = nearest <= p.range_m
        if p.dropout > 0.0:
            hit &= self._rng.random(hit.shape[0]) >= p.dropout
        index = np.flatnonzero(hit)
        rng_m = nearest[index]
        if p.range_noise_m > 0.0:
            rng_m = np.clip(rng_m + self._rng.normal(0.0, p.range_noise_m, rng_m.shape), 0.0, p.range_m)
        points = hit_points(origin, directions, index, rng_m)
        return Scan(t, origin.copy(), heading_rad, self._az[index], self._el[index], rng_m,
                    points, p.range_m, math.radians(p.elevation_deg[1]), math.radians(p.resolution_deg),
                    math.radians(p.elevation_deg[0]), math.radians(p.azimuth_deg[0]))
