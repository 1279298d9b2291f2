"""Seeded random missions for `panelnav eval`: obstacle fields the paper
never showed, drawn without looking at how the planner does on them.

Each seed gives one scenario (and the flight's turbulence and sensor seed):
a 1.6–2.4 km leg on a random bearing, the aircraft starting level at
120–250 m with its heading up to ±90° off the goal, mean wind up to 8 m/s
from anywhere, light-to-moderate Dryden turbulence, and 1–12 boxes
(footprint sides 20–500 m, heights 20–1,000 m, random yaw) of three kinds:
- ``clutter``: boxes scattered along the leg;
- ``gap``: two tall walls (250–500 m long, 300–1,000 m high) across the leg
  with an 80–200 m gap to thread, plus some clutter;
- ``wall``: a 350–500 m wall, 60–220 m high, across the leg to overfly,
  plus some clutter.
Boxes do not overlap (30 m apart), keep 150 m from the goal, and none is
within the sensor's range (300 m) of the start: the aircraft starts where it
has seen nothing yet, as in the paper's sets (150 m, tried first, put boxes
inside one turn radius of a start heading up to 90° off, and 6 of 20 runs
hit a box in their first 9 s).
Everything else (planner, map, aircraft, sensor) comes from a base scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
import shapely.affinity
import shapely.geometry
from shapely.geometry import Point, Polygon

from panelnav.scenario import ObstacleSpec, Scenario, Start, TurbulenceSpec, WindSpec

KINDS = ("clutter", "gap", "wall")
KIND_WEIGHTS = (0.6, 0.2, 0.2)
MAX_BOXES = 12
CLEAR_OF_GOAL_M = 150.0
SPACING_M = 30.0


@dataclass(frozen=True)
class Mission:
    scenario: Scenario
    kind: str
    straight_m: float


def _footprint(spec: ObstacleSpec) -> Polygon:
    (cx, cy), (length, width) = spec.center, spec.size
    rect = shapely.geometry.box(cx - length / 2, cy - width / 2, cx + length / 2, cy + width / 2)
    return shapely.affinity.rotate(rect, spec.yaw_deg, origin=(cx, cy))  # CCW from East, as planner.Box


def random_mission(seed: int, base: Scenario) -> Mission:
    """The mission for ``seed`` (deterministic), on top of ``base``'s settings."""
    rng = np.random.default_rng(seed)
    kind = str(rng.choice(KINDS, p=KIND_WEIGHTS))
    bearing = rng.uniform(0.0, 2 * math.pi)
    along = np.array([math.sin(bearing), math.cos(bearing)])
    across = np.array([math.cos(bearing), -math.sin(bearing)])
    length = rng.uniform(1600.0, 2400.0)
    start = np.array([0.0, 0.0, rng.uniform(120.0, 250.0)])
    goal = np.array([*(length * along), rng.uniform(100.0, 250.0)])
    # the aircraft starts where it has seen nothing yet (as in the paper's sets):
    # no obstacle within the sensor's range of the start
    clear_of = [(Point(start[:2]), max(base.sensor.range_m, CLEAR_OF_GOAL_M)), (Point(goal[:2]), CLEAR_OF_GOAL_M)]
    placed: list[ObstacleSpec] = []
    shapes: list[Polygon] = []

    def place(spec: ObstacleSpec) -> bool:
        shape = _footprint(spec)
        if any(shape.distance(p) < d for p, d in clear_of):
            return False
        if any(shape.distance(other) < SPACING_M for other in shapes):
            return False
        placed.append(spec)
        shapes.append(shape)
        return True

    heading_deg = math.degrees(bearing)
    if kind == "gap":
        gap = rng.uniform(80.0, 200.0)
        offset = rng.normal(0.0, 60.0)
        at = rng.uniform(0.35, 0.65) * length
        thick = rng.uniform(30.0, 80.0)
        for side in (-1.0, 1.0):
            wall_len = rng.uniform(250.0, 500.0)
            centre = at * along + (offset + side * (gap / 2 + wall_len / 2)) * across
            place(ObstacleSpec([float(centre[0]), float(centre[1])], [wall_len, thick],
                               float(rng.uniform(300.0, 1000.0)), -heading_deg))
    elif kind == "wall":
        at = rng.uniform(0.35, 0.65) * length
        centre = at * along + rng.normal(0.0, 80.0) * across
        place(ObstacleSpec([float(centre[0]), float(centre[1])],
                           [float(rng.uniform(350.0, 500.0)), float(rng.uniform(20.0, 60.0))],
                           float(rng.uniform(60.0, 220.0)), -heading_deg))
    n_clutter = int(rng.integers(1, MAX_BOXES + 1)) if kind == "clutter" else int(rng.integers(0, 5))
    for _ in range(300):
        if len(placed) >= min(MAX_BOXES, len(placed) + n_clutter) or n_clutter == 0:
            break
        centre = rng.uniform(0.1, 0.9) * length * along + rng.normal(0.0, 250.0) * across
        spec = ObstacleSpec([float(centre[0]), float(centre[1])],
                            [float(rng.uniform(20.0, 500.0)), float(rng.uniform(20.0, 500.0))],
                            float(rng.uniform(20.0, 1000.0)), float(rng.uniform(0.0, 180.0)))
        if place(spec):
            n_clutter -= 1
    if not placed:  # keep "1–12 boxes": one more try without the clutter budget
        for _ in range(300):
            centre = rng.uniform(0.3, 0.7) * length * along
            if place(ObstacleSpec([float(centre[0]), float(centre[1])], [100.0, 100.0], 300.0, 0.0)):
                break
    wind_speed, wind_dir = rng.uniform(0.0, 8.0), rng.uniform(0.0, 2 * math.pi)
    start_heading = (heading_deg + rng.uniform(-90.0, 90.0)) % 360.0
    scenario = msgspec.structs.replace(
        base, name=f"eval-{seed}", description=f"panelnav eval seed {seed} ({kind})",
        start=Start([float(v) for v in start], start_heading, base.start.airspeed_mps),
        goals=[[float(v) for v in goal]], obstacles=placed,
        wind=WindSpec([float(wind_speed * math.sin(wind_dir)), float(wind_speed * math.cos(wind_dir)), 0.0]),
        turbulence=TurbulenceSpec(float(rng.uniform(2.0, 7.7))), seed=seed,
        time_limit_s=float(max(300.0, 4.0 * length / base.start.airspeed_mps)))
    return Mission(scenario, kind, float(np.linalg.norm(goal - start)))
