"""A particle following u/|u| at 22 m/s from the start reaches the goal and
never enters an (unexpanded) obstacle: 30 seeded random fields of 1–10 boxes
and the paper's three obstacle sets, each with the full map known."""

from __future__ import annotations

import numpy as np
import pytest

from panelnav.scenario import load_scenario
from planner import Box, FieldParams, PotentialField
from planner.streamline import trace
from tests.conftest import SCENARIOS
from tests.fields import random_field


def densify(path: np.ndarray, pieces: int = 8) -> np.ndarray:
    """Points every step/8 along the path (steps are 5.5 m; boxes are >= 20 m)."""
    t = np.linspace(0.0, 1.0, pieces, endpoint=False)
    seg = path[1:] - path[:-1]
    return np.concatenate([(path[:-1] + f * seg) for f in t] + [path[-1:]])


def check_streamline(boxes: list[Box], start, goal, params: FieldParams | None = None) -> float:
    field = PotentialField.solve(boxes, start, goal, params)
    line = trace(field, speed_mps=22.0, dt_s=0.25, goal_radius_m=5.0)
    assert line.reached_goal, f"stopped {np.linalg.norm(line.positions[-1] - goal):.1f} m from the goal"
    pts = densify(line.positions)
    for index, box in enumerate(boxes):
        assert not box.contains(pts).any(), f"entered obstacle {index}"
    return min(float(box.distance(pts).min()) for box in boxes)


@pytest.mark.parametrize("seed", range(30))
def test_streamline_reaches_goal_without_entering_an_obstacle_random_field(seed):
    boxes, start, goal = random_field(seed)
    clearance = check_streamline(boxes, start, goal)
    assert clearance > 0


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_streamline_reaches_goal_without_entering_an_obstacle_paper_set(name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    clearance = check_streamline(sc.boxes(), sc.start.position_m, sc.goals[0], sc.planner.field_params())
    assert clearance > 0


def test_subdivision_frees_the_streamline_trapped_by_face_periphery_inflow():
    """Random field 113 of tests.fields (8 boxes): with one panel per face the
    particle stalls 4.4 m from box 6, where inflow at the face periphery meets
    the outflow around the centre (the weakness the paper admits in Sec. 5;
    1 of 300 such fields). Splitting faces 3 x 3 puts collocation points there."""
    boxes, start, goal = random_field(113)
    assert check_streamline(boxes, start, goal, FieldParams(subdivide=(3, 3))) > 0
