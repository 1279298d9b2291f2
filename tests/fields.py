"""Seeded random obstacle fields for the field and streamline tests."""

from __future__ import annotations

import numpy as np

from planner import Box


def random_field(seed: int, n_min: int = 1, n_max: int = 10) -> tuple[list[Box], np.ndarray, np.ndarray]:
    """1–10 boxes scattered along a random 1.5–2.5 km leg, none overlapping
    another (footprints 40 m apart) and none within 60 m of start or goal."""
    rng = np.random.default_rng(seed)
    heading = rng.uniform(0, 2 * np.pi)
    along = np.array([np.sin(heading), np.cos(heading), 0.0])
    across = np.array([np.cos(heading), -np.sin(heading), 0.0])
    start = np.array([0.0, 0.0, rng.uniform(100, 250)])
    length = rng.uniform(1500, 2500)
    goal = start + length * along
    goal[2] = rng.uniform(100, 250)
    boxes: list[Box] = []
    n = int(rng.integers(n_min, n_max + 1))
    for _ in range(200 * n):
        if len(boxes) == n:
            break
        centre = start + rng.uniform(0.15, 0.85) * length * along + rng.normal(0, 150) * across
        box = Box((centre[0], centre[1]), tuple(rng.uniform(20, 300, size=2)), rng.uniform(20, 600),
                  rng.uniform(0, 180))
        radius = 0.5 * np.hypot(*box.size)
        if any(np.hypot(box.center[0] - b.center[0], box.center[1] - b.center[1])
               < radius + 0.5 * np.hypot(*b.size) + 40 for b in boxes):
            continue
        if box.distance(np.array([start, goal])).min() < 60:
            continue
        boxes.append(box)
    return boxes, start, goal
