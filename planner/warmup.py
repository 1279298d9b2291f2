"""Every compiled kernel a planner uses, run once before it answers a vehicle.

Why: numba loads a kernel from its cache (or compiles it) at its first call,
holding the interpreter meanwhile. In the chain that made the first guidance
take 208 ms, and the first one after the first box was seen 18 ms (measured,
`panelnav bench chain` with the answer times logged): stalls an autopilot
flies through on the last command. `warm_up` flies a throwaway planner with
the same parameters a few steps towards a synthetic wall (the map's sweep,
clustering and cuts, the field's solve and flow, the safety monitor's
prediction and clearances), so a flight's first answers cost what the others
do. The template planner itself is not touched.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bridge.scan import Scan
from planner.local_map import connected_cells
from planner.mission import AvoidancePlanner
from planner.obstacles import Box
from planner.panel_cache import PanelMatrixCache
from planner.safety import BoxArrays, Snapshot

__all__ = ["warm_up"]

_WALL_Y_M = 180.0  # the synthetic wall: across the track, this far ahead of the start
_WALL_HALF_M = 60.0
_WALL_TOP_M = 300.0
_ALTITUDE_M = 150.0
_FAN = {"max_range_m": 300.0, "azimuth_min_rad": math.radians(-30.0), "elevation_min_rad": math.radians(-45.0),
        "elevation_max_rad": math.radians(30.0), "resolution_rad": math.radians(2.0)}
_MANY_BOXES = 16  # at least 64 panel rows at once (`planner._kernels_numba._PARALLEL_MIN_POINTS`): the P matrix's
# parallel kernel, which a box set built from scratch calls (paper-2 after its climb out) and the wall never does


def _wall_scan(t: float, origin: np.ndarray, first: int | None = None) -> Scan:
    """The fan's hits on the synthetic wall from ``origin``, heading North (only
    the ``first`` few of them, if given)."""
    step = _FAN["resolution_rad"]
    az, el = np.meshgrid(np.arange(_FAN["azimuth_min_rad"], -_FAN["azimuth_min_rad"] + 1e-9, step),
                         np.arange(_FAN["elevation_min_rad"], _FAN["elevation_max_rad"] + 1e-9, step),
                         indexing="ij")
    az, el = az.reshape(-1), el.reshape(-1)
    d = np.column_stack((np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)))
    r = (_WALL_Y_M - origin[1]) / d[:, 1]
    points = origin + r[:, None] * d
    hit = np.flatnonzero((r > 0.0) & (r <= _FAN["max_range_m"]) & (np.abs(points[:, 0]) <= _WALL_HALF_M)
                         & (points[:, 2] >= 0.0) & (points[:, 2] <= _WALL_TOP_M))[:first]
    return Scan(t, origin.copy(), 0.0, az[hit], el[hit], r[hit], points[hit], _FAN["max_range_m"],
                _FAN["elevation_max_rad"], _FAN["resolution_rad"], _FAN["elevation_min_rad"],
                _FAN["azimuth_min_rad"])


def warm_up(template: AvoidancePlanner) -> float:
    """Fly a copy of ``template``'s parameters at a wall: a guidance step with
    nothing in range (the empty field), then steps 180 m to 147 m before the
    wall (the map scrolled, its cluster cut, the field solved and re-solved,
    the monitor's check), then the monitor's clearance of the aircraft alone
    (an escape's start reads it), the labelling of a cluster's pieces (the
    map's height split, which the wall never needs), and a panel matrix of
    many boxes at once (its rows in parallel). Returns the seconds it took."""
    t0 = time.monotonic()
    planner = AvoidancePlanner([(0.0, 2000.0, _ALTITUDE_M)], template.field_params, template.map.params,
                               template.mission, template.airspeed_mps, template.vrate_limit_mps)
    v = template.airspeed_mps
    velocity = np.array([0.0, v, 0.0])
    for k, (y, first) in enumerate(((-250.0, None), (0.0, None), (11.0, 1), (22.0, None), (33.0, None))):
        t = 0.5 * k
        position = np.array([0.0, y, _ALTITUDE_M])
        planner.on_scan(_wall_scan(t, position, first))
        planner.guidance(t, position, velocity, refresh=True, aircraft=Snapshot(position, 0.0, 0.0, v, 0.0, velocity))
    BoxArrays(planner.known_boxes).clearance(np.array([[0.0, 0.0, _ALTITUDE_M]]))
    connected_cells(np.array([[0, 0], [2, 2]], dtype=np.int64))
    many = [Box((400.0 * k, 3000.0), (40.0, 40.0), 100.0) for k in range(_MANY_BOXES)]
    PanelMatrixCache().system(many, template.field_params.wingspan, template.field_params.subdivide)
    return time.monotonic() - t0
