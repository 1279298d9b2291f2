"""The fast solve path against independent routes: the rectangle kernels
against the per-panel kernel and adaptive cubature, the cached and
incremental P against one built from scratch, the iterative solve against
the LU, and the singularity check on every path."""

from __future__ import annotations

import threading

import numba
import numpy as np
import pytest
import scipy.linalg

from planner import Box, FieldParams, PotentialField, SingularPanelMatrixError
from planner import _kernels_numba as kn
from planner.obstacles import box_faces, expanded_mirrored_vertices, subdivide_quad
from planner.panel_cache import ITERATIVE_MIN_PANELS, PanelMatrixCache, build_system
from planner.panel_geometry import FaceGrid, PanelGeometry
from planner.panel_integrals import influence, normal_derivative_matrix
from planner.panels import Panels, panels_from_boxes
from planner.quadrature import rectangle_integrals
from tests.fields import random_field
from tests.test_panel_integrals import random_rectangle, sample_points


def rect_gradients(pts: np.ndarray, grid: FaceGrid) -> np.ndarray:
    """grad phi'_j(x_i), (N, m, 3), from the compiled cell velocity kernel with
    unit weights (u = -Σ w_j grad phi'_j when uniform flow and sink are off)."""
    m = grid.size
    out = np.empty((len(pts), m, 3))
    far_goal = np.array([1e9, 0.0, 0.0])
    for j in range(m):
        w = np.zeros(m)
        w[j] = 1.0
        out[:, j] = -kn.cell_flow_velocity(pts, w, grid.cells, np.zeros(3), far_goal, 0.0)
    return out


@pytest.mark.parametrize("sub", [(1, 1), (3, 2)])
def test_rectangle_kernel_equals_the_per_panel_kernel_and_cubature(rng, sub):
    """Near, in-plane, at edges and vertices, and far: the rectangle kernel's
    gradient equals the per-panel closed form to 1e-11 and scipy cubature to 1e-8."""
    k, l = sub
    checked = 0
    for kind in ("near", "plane", "edge", "far"):
        for _ in range(4):
            rect = random_rectangle(rng)
            grid = FaceGrid.from_faces(rect[None], k, l)
            cells = subdivide_quad(rect[None], k, l)[0]
            panels = Panels.from_vertices(cells)
            geom = PanelGeometry.from_panels(panels.vertices, panels.normals)
            pts = sample_points(rng, rect, kind, 12)
            if kind == "plane":  # exactly on a cell's plane inside a cell is the principal value: both 0
                pts = pts[np.abs(np.einsum("ij,j->i", pts - rect[0], panels.normals[0])) > 0]
            fast = rect_gradients(pts, grid)
            _, slow = influence(pts, geom, backend="numba")
            norm = np.linalg.norm(slow, axis=2)
            assert np.all(np.linalg.norm(fast - slow, axis=2) <= 1e-11 * norm + 1e-14), kind
            for i in range(0, len(pts), 4):  # cubature on a sample
                j = int(rng.integers(len(cells)))
                _, q_grad = rectangle_integrals(pts[i], cells[j])
                assert np.linalg.norm(fast[i, j] - q_grad) <= 1e-8 * np.linalg.norm(q_grad), (kind, pts[i])
                checked += 1
    assert checked >= 40


@pytest.mark.parametrize("sub", [(1, 1), (3, 3), (2, 4)])
def test_rectangle_panel_matrix_equals_the_per_panel_matrix(sub):
    boxes, _, _ = random_field(4, n_min=6)
    wingspan = 2.415
    panels = panels_from_boxes(boxes, wingspan, sub)
    geom = PanelGeometry.from_panels(panels.vertices, panels.normals)
    slow = normal_derivative_matrix(geom, panels.centres, backend="numba")
    system, how = build_system(boxes, wingspan, sub)
    assert how == "built" and system.faces is not None
    scale = np.abs(slow).max(axis=1, keepdims=True)
    assert np.all(np.abs(system.P - slow) <= 1e-13 * scale + 1e-10 * np.abs(slow))
    assert np.all(np.diag(system.P) == -2.0 * np.pi)


def _changed(boxes: list[Box]) -> list[list[Box]]:
    """Box sets one map update away: added, removed, changed, reordered, duplicated."""
    taller = Box(boxes[1].center, boxes[1].size, boxes[1].height + 7.0, boxes[1].yaw_deg)
    new = Box((boxes[0].center[0] + 900.0, boxes[0].center[1]), (40.0, 30.0), 80.0, 10.0)
    return [[*boxes, new], boxes[1:], [boxes[0], taller, *boxes[2:]], boxes[::-1], [new, *boxes[:2]]]


@pytest.mark.parametrize("sub", [(1, 1), (2, 3)])
def test_incremental_panel_matrix_equals_one_built_from_scratch(sub):
    boxes, _, _ = random_field(11, n_min=5)
    for after in _changed(boxes):
        cache = PanelMatrixCache()
        cache.system(boxes, 2.415, sub)
        incremental = cache.system(after, 2.415, sub)
        assert cache.counts["incremental"] == 1
        scratch, _ = build_system(after, 2.415, sub)
        np.testing.assert_allclose(incremental.P, scratch.P, rtol=1e-13, atol=0)
        # the kept boxes' panels and face grid are copied, the others computed: the same numbers
        for name in ("vertices", "centres", "normals", "areas", "owner"):
            np.testing.assert_array_equal(getattr(incremental.panels, name), getattr(scratch.panels, name), name)
        np.testing.assert_array_equal(incremental.faces.table, scratch.faces.table)
        np.testing.assert_array_equal(incremental.faces.cells, scratch.faces.cells)


def test_a_solve_for_the_same_boxes_reuses_the_factorisation_and_gives_the_same_field():
    boxes, start, goal = random_field(3, n_min=4)
    cache = PanelMatrixCache()
    first = PotentialField.solve(boxes, start, goal, cache=cache)
    system = cache.system(boxes, FieldParams().wingspan, (1, 1))
    assert system.lu is not None and cache.counts["reused"] == 1
    params = FieldParams(alpha=250.0)
    again = PotentialField.solve(boxes, start + 10.0, goal, params, cache=cache)
    assert cache.counts["reused"] == 2 and cache.counts["built"] == 1
    for cached, fresh in ((first, PotentialField.solve(boxes, start, goal)),
                          (again, PotentialField.solve(boxes, start + 10.0, goal, params))):
        np.testing.assert_allclose(cached.strengths, fresh.strengths, rtol=1e-13, atol=0)
        assert cached.a_max == pytest.approx(fresh.a_max, rel=1e-13)


def test_the_empty_map_fallback_does_not_evict_the_cached_boxes():
    boxes, start, goal = random_field(3, n_min=3)
    cache = PanelMatrixCache()
    PotentialField.solve(boxes, start, goal, cache=cache)
    PotentialField.solve([], start, goal, cache=cache)
    PotentialField.solve(boxes, start, goal, cache=cache)
    assert cache.counts["reused"] == 1


def _many_boxes(n: int) -> list[Box]:
    """n well separated boxes on a grid, 3x3-panelled: 54 panels each."""
    return [Box((120.0 * (i % 8), -300.0 - 130.0 * (i // 8)), (40.0 + 3 * i, 30.0), 60.0 + 5 * i, 7.0 * i)
            for i in range(n)]


def test_iterative_solve_gives_the_strengths_of_the_lu():
    boxes = _many_boxes(24)
    params = FieldParams(subdivide=(3, 3))
    assert len(boxes) * 54 >= ITERATIVE_MIN_PANELS
    cache = PanelMatrixCache()
    field = PotentialField.solve(boxes, (450, 0, 120), (450, -1600, 100), params, cache=cache)
    system = cache.system(boxes, params.wingspan, params.subdivide)
    assert system.iterations > 0 and system.lu is None  # GMRES served, no factorisation
    P = system.P
    W_A = np.column_stack((P @ field.strengths, field.panels.areas))  # any right-hand sides
    y_iter = system.solve(W_A, params.min_rcond)
    y_lu = scipy.linalg.solve(P, W_A)
    np.testing.assert_allclose(y_iter, y_lu, rtol=1e-11, atol=1e-12 * np.abs(y_lu).max())
    residual = np.linalg.norm(P @ y_iter - W_A, axis=0) / np.linalg.norm(W_A, axis=0)
    assert np.all(residual <= 1e-12)


def test_the_compiled_two_row_product_equals_blas_to_rounding(rng):
    A = rng.normal(size=(301, 257))
    V = rng.normal(size=(2, 257))
    out = kn.pair_times_transpose(V, A)
    np.testing.assert_allclose(out, V @ A.T, rtol=0, atol=1e-12 * np.abs(V).max() * np.abs(A).sum(axis=1).max())
    assert out.shape == (2, 301)


def test_coincident_boxes_raise_the_singular_matrix_error_on_the_iterative_path_too():
    boxes = _many_boxes(23)
    boxes.append(boxes[5])
    with pytest.raises(SingularPanelMatrixError):
        PotentialField.solve(boxes, (450, 0, 120), (450, -1600, 100), FieldParams(subdivide=(3, 3)))


def test_non_rectangular_faces_fall_back_to_the_per_panel_kernel():
    faces = box_faces(expanded_mirrored_vertices([Box((0, 0), (10, 20), 30)], 1.0))
    faces[0, 0, 2, 0] += 0.5  # one corner moved: a face that is no longer a rectangle
    with pytest.raises(ValueError):
        FaceGrid.from_faces(faces.reshape(-1, 4, 3), 1, 1)


def test_every_compiled_kernel_releases_the_gil_and_is_cached_on_disk():
    from sim_vehicle import _raycast_numba

    dispatchers = [v for module in (kn, _raycast_numba) for v in vars(module).values()
                   if isinstance(v, numba.core.registry.CPUDispatcher)]
    assert len(dispatchers) >= 10
    assert all(d.targetoptions.get("nogil") for d in dispatchers)
    assert all(type(d._cache).__name__ != "NullCache" for d in dispatchers)


def test_a_solve_on_a_background_thread_gives_the_same_field():
    boxes, start, goal = random_field(5, n_min=4)
    here = PotentialField.solve(boxes, start, goal)
    result: list[PotentialField] = []
    worker = threading.Thread(target=lambda: result.append(PotentialField.solve(boxes, start, goal)))
    worker.start()
    probe = here.velocity(np.array([[0.0, 0.0, 150.0]] * 200))  # answering meanwhile
    worker.join()
    np.testing.assert_array_equal(result[0].strengths, here.strengths)
    assert np.all(np.isfinite(probe))


@numba.njit
def _apply_vec(y, x, out_log, out_atan):
    for i in range(x.shape[0]):
        out_log[i] = kn._log1p_vec(abs(x[i]))
        out_atan[i] = kn._atan2_vec(y[i], x[i])


def test_arithmetic_log1p_and_atan2_are_within_a_few_ulp_of_libm():
    """The vectorisable log1p and atan2 of the cell kernels against math's, over
    300 decades and every quadrant, signed zeros included."""
    rng = np.random.default_rng(7)
    n = 200_000
    mag = 10 ** rng.uniform(-150, 150, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    y = np.concatenate([mag * np.sin(ang), rng.normal(size=n), 1e-12 * rng.normal(size=n), [0.0, -0.0, 0.0, -0.0, 1.0]])
    x = np.concatenate([mag * np.cos(ang), 10 ** rng.uniform(-18, 300, n), rng.uniform(0, 1, n),
                        [1.0, 1.0, -1.0, -1.0, 0.0]])
    out_log, out_atan = np.empty_like(x), np.empty_like(x)
    _apply_vec(y, x, out_log, out_atan)
    ref_log = np.log1p(np.abs(x))
    ref_atan = np.arctan2(y, x)
    assert np.all(np.abs(out_log - ref_log) <= 2 * np.spacing(ref_log) + 1e-320)
    assert np.all(np.abs(out_atan - ref_atan) <= 3 * np.spacing(np.abs(ref_atan)) + 1e-320)
    np.testing.assert_array_equal(np.signbit(out_atan[-5:]), np.signbit(ref_atan[-5:]))


def test_the_planners_re_solves_at_other_alphas_and_without_a_box_reuse_its_panel_matrix():
    """planner.mission's adaptation re-solves the same boxes at 2 α (and maybe a
    third α), then without the farthest box: one P is built, the rest reused."""
    from planner.mission import AvoidancePlanner
    from tests.test_mission_field import GOAL, NEEDS_OTHER_ALPHA, NO_ALPHA, PARAMS, START

    planner = AvoidancePlanner([GOAL], PARAMS)
    planner._boxes, planner._leg_start = list(NEEDS_OTHER_ALPHA), START.copy()
    planner._ensure_field(START)
    counts = planner._panel_cache.counts
    assert counts["built"] == 1 and counts["reused"] >= 1
    fresh = PotentialField.solve(NEEDS_OTHER_ALPHA, START, GOAL, planner.field.params)
    np.testing.assert_allclose(planner.field.strengths, fresh.strengths, rtol=1e-13, atol=0)
    planner._boxes = list(NO_ALPHA)
    planner._ensure_field(START)
    assert counts["built"] == 2 and counts["incremental"] >= 1  # the farthest box left out: no new rows
