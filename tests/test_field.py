"""The solved field obeys the physics it was built for (DESIGN.md, "The panel
method, with consistent signs"), checked by routes independent of the solve."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.scenario import load_scenario
from planner import (
    Box,
    DegenerateGeometryError,
    FieldParams,
    GoalInsideObstacleError,
    InfeasibleFieldError,
    PotentialField,
    SingularPanelMatrixError,
)
from planner.panels import Panels
from tests.conftest import SCENARIOS
from tests.fields import random_field


def outflow_just_outside(field: PotentialField) -> np.ndarray:
    """n_i · u evaluated by `velocity` a hair outside each panel centre: does
    not reuse the solve's matrix P."""
    p = field.panels
    eps = 1e-7 * np.sqrt(p.areas)
    u = field.velocity(p.centres + eps[:, None] * p.normals)
    return np.einsum("ij,ij->i", u, p.normals)


def fields_under_test():
    for seed in range(30):
        boxes, start, goal = random_field(seed)
        yield f"random-{seed}", boxes, start, goal, (1, 1)
        if seed % 5 == 0:
            yield f"random-{seed}-3x3", boxes, start, goal, (3, 3)
    for name in ("paper-1", "paper-2", "paper-3"):
        sc = load_scenario(SCENARIOS / f"{name}.yaml")
        yield name, sc.boxes(), np.array(sc.start.position_m), np.array(sc.goals[0]), (1, 1)


@pytest.mark.parametrize(("name", "boxes", "start", "goal", "sub"), list(fields_under_test()),
                         ids=lambda v: v if isinstance(v, str) else "")
def test_after_every_solve_flow_leaves_each_panel_at_a_times_area_and_converges(name, boxes, start, goal, sub):
    params = FieldParams(subdivide=sub)
    field = PotentialField.solve(boxes, start=start, goal=goal, params=params)
    target = field.a * field.panels.areas
    assert np.all(target > 0)
    assert field.a == pytest.approx(params.safety_ratio * field.a_max)
    np.testing.assert_allclose(outflow_just_outside(field), target, rtol=1e-4, atol=1e-5 * target.max())
    assert field.total_source_strength < field.lambda_g
    assert field.lambda_g == pytest.approx(params.alpha * field.panels.areas.sum())


def test_a_max_is_where_total_source_strength_meets_the_sink(rng):
    boxes, start, goal = random_field(3)
    field = PotentialField.solve(boxes, start, goal)
    # re-solve at a = a_max by the paper's linear system, independently of the stored strengths
    from planner.panel_integrals import normal_derivative_matrix

    P = normal_derivative_matrix(field.geometry, field.panels.centres, backend="numpy")
    u_ext = field.params.U * field.flow_direction - field.lambda_g * (field.panels.centres - goal) / (
        np.linalg.norm(field.panels.centres - goal, axis=1) ** 3)[:, None]
    W = np.einsum("ij,ij->i", field.panels.normals, u_ext)
    strengths_at_max = np.linalg.solve(P, W - field.a_max * field.panels.areas)
    assert field.panels.areas @ strengths_at_max == pytest.approx(field.lambda_g, rel=1e-9)


def test_velocity_is_minus_the_gradient_of_the_potential(rng):
    boxes, start, goal = random_field(5)
    field = PotentialField.solve(boxes, start, goal)
    pts = start + rng.uniform(-300, 300, size=(40, 3)) + np.array([0, 0, 200.0])
    h = 1e-3
    fd = np.empty_like(pts)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        fd[:, axis] = -(field.potential(pts + step) - field.potential(pts - step)) / (2 * h)
    u = field.velocity(pts)
    np.testing.assert_allclose(fd, u, rtol=1e-5, atol=1e-6 * np.abs(u).max())


def test_mirror_symmetric_configuration_gives_mirrored_strengths_and_velocities():
    start, goal = np.array([0.0, 0.0, 180.0]), np.array([0.0, -2000.0, 150.0])  # plane x = 0
    boxes = [Box((150, -800), (200, 80), 300, 30.0), Box((-150, -800), (200, 80), 300, -30.0),
             Box((0, -1300), (150, 150), 120, 0.0)]
    field = PotentialField.solve(boxes, start, goal, FieldParams(subdivide=(2, 2)))
    mirror = np.array([-1.0, 1.0, 1.0])
    centres = field.panels.centres
    # pair every panel with the one at its mirrored centre
    d = np.linalg.norm(centres[:, None, :] - (centres * mirror)[None, :, :], axis=2)
    partner = d.argmin(axis=1)
    assert np.all(d[np.arange(len(centres)), partner] < 1e-6)
    np.testing.assert_allclose(field.strengths[partner], field.strengths, rtol=1e-9,
                               atol=1e-12 * np.abs(field.strengths).max())
    rng = np.random.default_rng(7)
    pts = rng.uniform([-600, -2500, 0], [600, 200, 600], size=(200, 3))
    np.testing.assert_allclose(field.velocity(pts * mirror), field.velocity(pts) * mirror, rtol=1e-9, atol=1e-9)


def test_no_obstacle_uses_the_empty_sink_and_flies_straight_at_the_goal():
    field = PotentialField.solve([], start=[(0.0, 0.0, 180.0)][0], goal=(300.0, -2000.0, 150.0))
    assert field.lambda_g == 1000.0
    assert field.strengths.shape == (0,)
    u = field.velocity([[0.0, 0.0, 180.0]])[0]
    leg = np.array([300.0, -2000.0, -30.0])
    assert np.cross(u, leg) == pytest.approx(np.zeros(3), abs=1e-9 * np.linalg.norm(u) * np.linalg.norm(leg))
    assert u @ leg > 0


def test_inputs_may_be_lists_of_tuples_or_arrays():
    boxes = [Box((0, -800), (200, 200), 300)]
    a = PotentialField.solve(boxes, start=[0, 0, 180], goal=(0, -2000, 150))
    b = PotentialField.solve(boxes, start=np.array([0, 0, 180.0]), goal=np.array([0, -2000, 150.0]))
    np.testing.assert_array_equal(a.strengths, b.strengths)
    np.testing.assert_array_equal(a.velocity([(0, 0, 180), (10, -100, 200)]),
                                  b.velocity(np.array([[0, 0, 180.0], [10, -100, 200]])))
    assert isinstance(a.panels, Panels) and a.panels.vertices.shape == (6, 4, 3)
    assert a.panels.centres.shape == (6, 3) and a.panels.normals.shape == (6, 3) and a.panels.areas.shape == (6,)
    assert a.potential([(0, 0, 180)]).shape == (1,)


def test_numpy_and_compiled_paths_give_the_same_field(monkeypatch):
    boxes, start, goal = random_field(9)
    compiled = PotentialField.solve(boxes, start, goal)
    monkeypatch.setenv("PANELNAV_KERNELS", "numpy")
    plain = PotentialField.solve(boxes, start, goal)
    np.testing.assert_allclose(plain.strengths, compiled.strengths, rtol=1e-10, atol=1e-10)
    pts = np.random.default_rng(1).uniform(-500, 500, size=(100, 3)) + start
    np.testing.assert_allclose(plain.velocity(pts), compiled.velocity(pts), rtol=1e-10, atol=1e-9)


def test_goal_inside_an_expanded_obstacle_is_a_typed_error():
    box = Box((0, -800), (200, 200), 300)
    with pytest.raises(GoalInsideObstacleError) as info:
        PotentialField.solve([box], (0, 0, 180), (0, -800 + 101, 150))  # inside by the wingspan margin
    assert info.value.box_index == 0


def test_a_sink_too_weak_for_the_uniform_flow_is_infeasible_and_says_why():
    # With a vanishing sink, what decides a_max is the uniform flow's net
    # inflow through the one-panel-per-face collocation, which is not zero.
    boxes, start, goal = random_field(1)
    with pytest.raises(InfeasibleFieldError, match="a_max") as info:
        PotentialField.solve(boxes, start, goal, FieldParams(alpha=1e-9))
    assert info.value.a_max <= 0


def test_coincident_obstacles_make_a_singular_matrix_error():
    box = Box((0, -800), (100, 100), 100)
    with pytest.raises(SingularPanelMatrixError):
        PotentialField.solve([box, box], (0, 0, 100), (0, -2000, 100))


@pytest.mark.parametrize("bad", [
    {"start": (0, 0, 0), "goal": (0, 0, 0)},
    {"start": (0, 0), "goal": (0, 1, 0)},
    {"start": (0, float("nan"), 0), "goal": (0, 1, 0)},
])
def test_degenerate_leg_is_a_clear_error(bad):
    with pytest.raises(DegenerateGeometryError):
        PotentialField.solve([], **bad)


@pytest.mark.parametrize("kwargs", [{"safety_ratio": 1.0}, {"safety_ratio": 0.0}, {"alpha": -1},
                                    {"U": float("nan")}, {"subdivide": (0, 1)}, {"subdivide": (1.5, 1)}])
def test_bad_parameters_name_the_field(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        FieldParams(**kwargs)


def test_the_goal_inside_check_answers_as_the_box_frame_does(rng):
    """`_inside_expanded` (scalar, asked for every box at every solve) against
    `Box.to_local`'s array form of the same test, on random boxes and points,
    points on the grown faces included."""
    from planner.field import _inside_expanded

    inside = 0
    for _ in range(3000):
        box = Box(tuple(rng.uniform(-300, 300, 2)), tuple(rng.uniform(5, 200, 2)), rng.uniform(10, 500),
                  rng.uniform(0, 180))
        wingspan = float(rng.uniform(0, 5))
        point = np.array([*rng.uniform(-400, 400, 2), rng.uniform(-50, 550)])
        if rng.uniform() < 0.3:  # near the box
            point[:2] = np.asarray(box.center) + rng.uniform(-100, 100, 2)
        elif rng.uniform() < 0.2:  # on a grown face, along the box's length axis
            c, s = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
            reach = box.size[0] / 2 + wingspan
            point[:2] = (box.center[0] + reach * c, box.center[1] + reach * s)
        local = box.to_local(point)[0]
        expected = bool(abs(local[0]) < box.size[0] / 2 + wingspan and abs(local[1]) < box.size[1] / 2 + wingspan
                        and abs(local[2]) < box.height + wingspan)
        inside += expected
        assert _inside_expanded(box, point, wingspan) == expected
    assert inside > 150
