"""Compiled nearest-hit ray casting for the range finder: the slab method of
`sim_vehicle.range_finder.ray_box_distances`, one beam at a time, keeping only
the nearest box. The numpy version stays the reference the tests compare with."""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def nearest_hits(origin, heading, az, cos_el, sin_el, centre, cos_yaw, sin_yaw, half, height, cull=True):
    """Directions (n, 3) and nearest entry distance (n,) (inf: no box) of each beam.

    A beam whose bearing misses a box's footprint circle (half its diagonal
    round its centre, seen from the origin) cannot enter the box, so its slab
    test is skipped: the same distances, for a few operations per beam and
    box instead of a rotation and three divisions. (A beam's horizontal track
    runs along its bearing at any elevation; a vertical one stays over the
    origin, and with the origin inside a circle every beam is tested.) The
    test is made once per azimuth, which the fan's beams share in runs. The
    angular margin (1e-9 rad) keeps a beam grazing a corner in the test.
    ``cull=False`` tests every beam against every box (the tests' reference).
    """
    n = az.shape[0]
    m = centre.shape[0]
    dirs = np.empty((n, 3))
    nearest = np.full(n, np.inf)
    bearing_to = np.empty(m)
    half_angle = np.empty(m)  # > pi: the origin is within the circle, every bearing is tested
    for j in range(m):
        de, dn = centre[j, 0] - origin[0], centre[j, 1] - origin[1]
        distance = math.hypot(de, dn)
        radius = math.hypot(half[j, 0], half[j, 1])
        bearing_to[j] = math.atan2(de, dn)
        half_angle[j] = math.asin(radius / distance) + 1e-9 if distance > radius else 4.0
    facing = np.ones(m, dtype=np.bool_)  # the boxes the current azimuth's bearing can enter
    last_az, sin_b, cos_b = np.nan, 0.0, 0.0
    for i in range(n):
        if az[i] != last_az:  # the fan is azimuth-major: bearing, its sine and cosine once per column
            last_az = az[i]
            bearing = heading + az[i]
            sin_b, cos_b = math.sin(bearing), math.cos(bearing)
            for j in range(m):
                off = (bearing - bearing_to[j] + math.pi) % (2.0 * math.pi) - math.pi
                facing[j] = not cull or abs(off) <= half_angle[j]
        d0 = cos_el[i] * sin_b
        d1 = cos_el[i] * cos_b
        d2 = sin_el[i]
        dirs[i, 0] = d0
        dirs[i, 1] = d1
        dirs[i, 2] = d2
        for j in range(m):
            if not facing[j]:
                continue
            oe = origin[0] - centre[j, 0]
            on = origin[1] - centre[j, 1]
            c = cos_yaw[j]
            s = sin_yaw[j]
            o = (c * oe + s * on, -s * oe + c * on, origin[2])
            d = (c * d0 + s * d1, -s * d0 + c * d1, d2)
            lo = (-half[j, 0], -half[j, 1], 0.0)
            hi = (half[j, 0], half[j, 1], height[j])
            t_near = 0.0
            t_far = np.inf
            hit = True
            for axis in range(3):
                if d[axis] == 0.0:
                    if o[axis] < lo[axis] or o[axis] > hi[axis]:
                        hit = False
                        break
                    continue
                t1 = (lo[axis] - o[axis]) / d[axis]
                t2 = (hi[axis] - o[axis]) / d[axis]
                if t1 > t2:
                    t1, t2 = t2, t1
                t_near = max(t_near, t1)
                t_far = min(t_far, t2)
                if t_near > t_far:
                    hit = False
                    break
            if hit and t_near < nearest[i]:
                nearest[i] = t_near
    return dirs, nearest


@nb.njit(cache=True, nogil=True)
def hit_points(origin, directions, index, range_m):
    """``origin + directions[index] * range_m[:, None]`` in one pass: the hit
    points (k, 3) of the beams ``index`` at their ranges (the same operations
    on the same numbers, without the three temporary arrays)."""
    k = index.shape[0]
    out = np.empty((k, 3))
    for q in range(k):
        i = index[q]
        r = range_m[q]
        for a in range(3):
            out[q, a] = origin[a] + directions[i, a] * r
    return out
