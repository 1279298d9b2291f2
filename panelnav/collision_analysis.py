"""Was a collision avoidable? (`panelnav eval`, issue 12.)

For a flight that hit a true obstacle:

- the *hit box* is the true box the aircraft touched first;
- it was *detected* at the first guidance step at which a known (map) box
  overlapped its footprint;
- from the aircraft's state logged at that step, each escape manoeuvre of
  `planner.safety` (hard left / right, maximum climb, climbing turns each way)
  is flown in the simulator's own aircraft model (`sim_vehicle.aircraft`, mean
  wind, no turbulence) for ``horizon_s`` against the *true* obstacles;
- the collision was **avoidable** if any of them stays clear of every true
  box, and **unavoidable at detection** otherwise;
- *coverage at contact*: the share of the hit box's true footprint that the
  known boxes covered at the moment of contact (the map's view of it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely.affinity
import shapely.geometry
from shapely.ops import unary_union

from panelnav.scenario import safety_model
from planner import Box
from planner.safety import BoxArrays, escape_airspeed_mps
from sim_vehicle.aircraft import Aircraft, AircraftParams, AircraftState
from sim_vehicle.simulation import Clearance

HORIZON_S = 40.0
CLIMB_STRAIGHT_S = 8.0


def footprint(center: Any, size: Any, yaw_deg: float) -> shapely.geometry.Polygon:
    (cx, cy), (a, b) = center, size
    rect = shapely.geometry.box(cx - a / 2, cy - b / 2, cx + a / 2, cy + b / 2)
    return shapely.affinity.rotate(rect, yaw_deg, origin=(cx, cy))


def fly_escape(ap: AircraftParams, state: AircraftState, name: str, wind: np.ndarray, boxes: list[Box],
               horizon_s: float = HORIZON_S, climb_side: float = -1.0, airspeed_mps: float | None = None) -> float:
    """Fly one escape in the simulator's aircraft model (commands at 10 Hz, as the
    monitor sends them, at ``airspeed_mps``: the monitor's escape airspeed; None:
    cruise); returns the minimum clearance to ``boxes`` (0 = hit)."""
    speed = ap.cruise_airspeed_mps if airspeed_mps is None else airspeed_mps
    s = AircraftState(state.t, state.position.copy(), state.heading_rad, state.airspeed_mps, state.vrate_mps,
                      state.bank_rad)
    aircraft = Aircraft(ap, s)
    hold = s.heading_rad
    heading = vrate = 0.0
    track = []
    for k in range(round(horizon_s / 0.02)):
        t = k * 0.02
        if k % 5 == 0:
            if name == "climb" and t < CLIMB_STRAIGHT_S:
                heading, vrate = hold, ap.vrate_limit_mps
            else:
                turn = climb_side if name == "climb" else (-1.0 if name.endswith("left") else 1.0)
                heading = (s.heading_rad + turn * 0.5 * math.pi) % (2 * math.pi)
                vrate = ap.vrate_limit_mps if name.startswith("climb") else 0.0
        aircraft.step(0.02, heading, vrate, speed, wind)
        track.append(s.position)
    return float(BoxArrays(boxes).clearance(np.array(track)).min())


def analyse_collision(result: Any) -> dict[str, Any]:
    """Classify the first collision of a `panelnav.fly.FlightResult` (see the module docstring)."""
    sc = result.scenario
    ap = sc.aircraft_params
    assert ap is not None
    clearance = result.column("clearance_m")
    hits = np.flatnonzero(clearance <= 0.0)
    if hits.size == 0:
        return {}
    k = int(hits[0])
    col = {name: result.column(name) for name in ("t_s", "east_m", "north_m", "up_m", "heading_deg", "airspeed_mps",
                                                   "vrate_mps", "bank_deg")}
    contact = np.array([col["east_m"][k], col["north_m"][k], col["up_m"][k]])
    true = sc.boxes()
    hit_index = int(np.argmin([Clearance([b])(contact) for b in true]))
    hit = true[hit_index]
    hit_shape = footprint(hit.center, hit.size, hit.yaw_deg)
    t_contact = col["t_s"][k]
    detected_t = None
    coverage = 0.0
    for entry in result.box_history:
        if entry["t_s"] > t_contact + 1e-9:
            break
        shapes = [footprint(b.center, b.size, b.yaw_deg) for b in entry["boxes"]]
        over = [s for s in shapes if s.intersects(hit_shape)]
        if over and detected_t is None:
            detected_t = entry["t_s"]
        coverage = unary_union(over).intersection(hit_shape).area / hit_shape.area if over else 0.0
    out: dict[str, Any] = {"hit_box": hit_index, "contact_t_s": round(float(t_contact), 2),
                           "coverage_at_contact": round(float(coverage), 3)}
    if detected_t is None:
        return out | {"avoidable": False, "detected_t_s": None, "known_for_s": 0.0, "escapes_clear": []}
    j = int(np.searchsorted(col["t_s"], detected_t - 1e-9))
    position = np.array([col["east_m"][j], col["north_m"][j], col["up_m"][j]])
    state = AircraftState(float(col["t_s"][j]), position, math.radians(col["heading_deg"][j]),
                          float(col["airspeed_mps"][j]), float(col["vrate_mps"][j]), math.radians(col["bank_deg"][j]))
    wind = np.array(sc.wind.mean_mps, dtype=float)
    safety = sc.mission.safety
    speed = escape_airspeed_mps(safety, safety.model or safety_model(ap))
    clear = []
    for name, side in (("hard_left", 0.0), ("hard_right", 0.0), ("climb_left", 0.0), ("climb_right", 0.0),
                       ("climb", -1.0), ("climb", 1.0)):
        if fly_escape(ap, state, name, wind, true, climb_side=side, airspeed_mps=speed) > 0.0:
            clear.append(name if name != "climb" else f"climb then {'left' if side < 0 else 'right'}")
    return out | {"avoidable": bool(clear), "detected_t_s": round(float(detected_t), 2),
                  "known_for_s": round(float(t_contact - detected_t), 2), "escapes_clear": clear}
