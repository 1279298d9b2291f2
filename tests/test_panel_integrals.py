"""The panel closed forms against independent routes: adaptive quadrature,
Gauss's theorem, the self-term limit, and the two kernels against each other."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import cubature

from planner.panel_integrals import PanelGeometry, influence, normal_derivative_matrix
from planner.panels import Panels
from planner.quadrature import rectangle_integrals


def random_rectangle(rng: np.random.Generator) -> np.ndarray:
    """A rectangle of random size, orientation and position, (4, 3), CCW about its normal."""
    length, width = rng.uniform(0.5, 20.0, size=2)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    e1, e2 = q[:, 0], q[:, 1]
    origin = rng.uniform(-50, 50, size=3)
    return np.array([origin, origin + length * e1, origin + length * e1 + width * e2,
                     origin + width * e2])


def sample_points(rng: np.random.Generator, rect: np.ndarray, kind: str, n: int) -> np.ndarray:
    """Points off the panel of a given kind, in the panel frame then mapped out."""
    v0, v1, v3 = rect[0], rect[1], rect[3]
    lu, lv = np.linalg.norm(v1 - v0), np.linalg.norm(v3 - v0)
    eu, ev = (v1 - v0) / lu, (v3 - v0) / lv
    en = np.cross(eu, ev)
    size = max(lu, lv)
    pts = []
    while len(pts) < n:
        if kind == "near":  # within 3 panel sizes
            u, v = rng.uniform(-1, 2) * lu, rng.uniform(-1, 2) * lv
            z = rng.uniform(-3, 3) * size
        elif kind == "plane":  # within 1e-3 panel sizes of the plane, inside and outside
            u, v = rng.uniform(-0.5, 1.5) * lu, rng.uniform(-0.5, 1.5) * lv
            z = rng.choice([-1, 1]) * 10 ** rng.uniform(-4, -3) * size
            if rng.random() < 0.2:
                z = 0.0
                if 0 <= u <= lu and 0 <= v <= lv:
                    continue  # exactly on the panel: excluded
        elif kind == "edge":  # within 1e-3 .. 1e-2 sizes of an edge or a vertex, or on an edge's extension
            corner = rng.integers(4)
            cu, cv = (0.0 if corner in (0, 3) else lu), (0.0 if corner in (0, 1) else lv)
            mode = rng.integers(3)
            if mode == 0:  # near a vertex
                d = rng.normal(size=3)
                d *= 10 ** rng.uniform(-3, -2) * size / np.linalg.norm(d)
                u, v, z = cu + d[0], cv + d[1], d[2]
            elif mode == 1:  # near an edge, off the panel
                along = rng.uniform(0, 1)
                u, v = (along * lu, cv) if rng.random() < 0.5 else (cu, along * lv)
                ang = rng.uniform(0, 2 * np.pi)
                rad = 10 ** rng.uniform(-3, -2) * size
                du, dz = rad * np.cos(ang), rad * np.sin(ang)
                if v in (0.0, lv) and u not in (0.0, lu):
                    v += du if v == lv else -du
                else:
                    u += du if u == lu else -du
                z = dz
            else:  # on the extension of an edge line, in the plane
                ext = 10 ** rng.uniform(-3, 0.5) * size
                u, v = (-ext if rng.random() < 0.5 else lu + ext), cv
                z = 0.0
            if z == 0.0 and 0 <= u <= lu and 0 <= v <= lv:
                continue
        elif kind == "far":  # 10 .. 1e4 panel sizes away
            d = rng.normal(size=3)
            d *= 10 ** rng.uniform(1, 4) * size / np.linalg.norm(d)
            u, v, z = lu / 2 + d[0], lv / 2 + d[1], d[2]
        else:
            raise ValueError(kind)
        pts.append(v0 + u * eu + v * ev + z * en)
    return np.array(pts)


def geometry_of(rect: np.ndarray) -> PanelGeometry:
    panels = Panels.from_vertices(rect[None])
    return PanelGeometry.from_panels(panels.vertices, panels.normals)


def test_closed_form_matches_adaptive_quadrature_at_1000_points(rng):
    """Both kernels, 1000 points: generic, within 1e-3 sizes of the plane,
    within 1e-3..1e-2 sizes of edges and vertices or on edge extensions, and
    10..1e4 sizes away. Relative error <= 1e-8 (vector norm for the gradient)."""
    kinds = {"near": 300, "plane": 240, "edge": 260, "far": 200}
    worst: dict[tuple[str, str], float] = {}
    count = 0
    for kind, n in kinds.items():
        for _ in range(n // 20):
            rect = random_rectangle(rng)
            geom = geometry_of(rect)
            pts = sample_points(rng, rect, kind, 20)
            oracle = [rectangle_integrals(x, rect) for x in pts]
            for backend in ("numba", "numpy"):
                phi, grad = influence(pts, geom, backend=backend)
                for i, (q_phi, q_grad) in enumerate(oracle):
                    err_phi = abs(phi[i, 0] - q_phi) / abs(q_phi)
                    err_grad = np.linalg.norm(grad[i, 0] - q_grad) / np.linalg.norm(q_grad)
                    key = (backend, kind)
                    worst[key] = max(worst.get(key, 0.0), err_phi, err_grad)
                    assert err_phi <= 1e-8, (backend, kind, pts[i], phi[i, 0], q_phi)
                    assert err_grad <= 1e-8, (backend, kind, pts[i], grad[i, 0], q_grad)
            count += len(pts)
    assert count >= 1000
    print("worst relative error by (backend, kind):", worst)


def test_numba_and_numpy_kernels_agree(rng):
    rects = np.array([random_rectangle(rng) for _ in range(40)])
    panels = Panels.from_vertices(rects)
    geom = PanelGeometry.from_panels(panels.vertices, panels.normals)
    pts = np.concatenate([sample_points(rng, rects[i], k, 10)
                          for i, k in enumerate(["near", "plane", "edge", "far"] * 10)])
    phi_a, grad_a = influence(pts, geom, backend="numba")
    phi_b, grad_b = influence(pts, geom, backend="numpy")
    scale_phi = np.abs(phi_b) + 1e-300
    assert np.all(np.abs(phi_a - phi_b) <= 1e-11 * scale_phi + 1e-13 * np.abs(phi_b).max())
    gnorm = np.linalg.norm(grad_b, axis=2)
    assert np.all(np.linalg.norm(grad_a - grad_b, axis=2) <= 1e-11 * gnorm + 1e-14)
    p_a = normal_derivative_matrix(geom, panels.centres, backend="numba")
    p_b = normal_derivative_matrix(geom, panels.centres, backend="numpy")
    np.testing.assert_allclose(p_a, p_b, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_self_term_tends_to_minus_two_pi_just_outside(rng, backend):
    for _ in range(10):
        rect = random_rectangle(rng)
        panels = Panels.from_vertices(rect[None])
        geom = PanelGeometry.from_panels(panels.vertices, panels.normals)
        size = np.sqrt(panels.areas[0])
        # at the centre and at a random interior point
        w = rng.uniform(0.1, 0.9, size=2)
        interior = rect[0] + w[0] * (rect[1] - rect[0]) + w[1] * (rect[3] - rect[0])
        for base in (panels.centres[0], interior):
            errors = []
            for eps in (1e-3, 1e-5, 1e-7):
                x = base + eps * size * panels.normals[0]
                _, grad = influence(x[None], geom, backend=backend)
                errors.append(abs(grad[0, 0] @ panels.normals[0] + 2 * np.pi))
            # n·grad phi' = -Ω and Ω = 2π - O(eps): the error shrinks linearly
            assert errors[1] < 0.02 * errors[0] and errors[2] < 0.02 * errors[1] + 1e-13
            assert errors[2] < 1e-5
            # and from the other side the limit is +2π
            x = base - 1e-7 * size * panels.normals[0]
            _, grad = influence(x[None], geom, backend=backend)
            assert abs(grad[0, 0] @ panels.normals[0] - 2 * np.pi) < 1e-5


def _box_flux(geom: PanelGeometry, lo: np.ndarray, hi: np.ndarray) -> float:
    """Flux of grad phi' out of the axis-aligned box [lo, hi], by adaptive cubature."""
    total = 0.0
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for side, sign in ((lo[axis], -1.0), (hi[axis], 1.0)):
            def f(uv, axis=axis, others=others, side=side, sign=sign):
                pts = np.empty((uv.shape[0], 3))
                pts[:, axis] = side
                pts[:, others[0]] = uv[:, 0]
                pts[:, others[1]] = uv[:, 1]
                _, grad = influence(pts, geom)
                return sign * grad[:, 0, axis]
            res = cubature(f, [lo[others[0]], lo[others[1]]], [hi[others[0]], hi[others[1]]],
                           rtol=1e-10, atol=1e-12)
            total += float(res.estimate)
    return total


def test_gauss_theorem_flux_through_enclosing_box_is_minus_four_pi_area(rng):
    for _ in range(4):
        rect = random_rectangle(rng)
        panels = Panels.from_vertices(rect[None])
        geom = PanelGeometry.from_panels(panels.vertices, panels.normals)
        lo = rect.min(axis=0) - rng.uniform(0.5, 3.0, size=3)
        hi = rect.max(axis=0) + rng.uniform(0.5, 3.0, size=3)
        flux = _box_flux(geom, lo, hi)
        assert flux == pytest.approx(-4 * np.pi * panels.areas[0], rel=1e-7)
        # a box beside the panel encloses no source: zero flux
        shift = (hi - lo) * 1.5
        zero = _box_flux(geom, lo + shift, hi + shift)
        assert abs(zero) < 1e-7 * 4 * np.pi * panels.areas[0]


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_finite_everywhere_off_the_panel_and_point_source_far_away(rng, backend):
    rect = np.array([[0, 0, 0], [4.0, 0, 0], [4.0, 2.0, 0], [0, 2.0, 0]])
    geom = geometry_of(rect)
    tricky = np.array([
        [6.0, 0.0, 0.0], [-3.0, 2.0, 0.0], [2.0, -5.0, 0.0],  # on edge extensions, in plane
        [4.0 + 1e-12, 1.0, 0.0], [2.0, 2.0 + 1e-14, 0.0],  # a hair outside an edge
        [4.0, 2.0, 1e-13], [0.0, 0.0, -1e-15],  # above / below a vertex
        [4.0 + 1e-9, 2.0 + 1e-9, 0.0],  # beside a vertex in plane
        [1e9, -2e9, 3e9], [1e-300, 1.0, 1e-300],
    ])
    phi, grad = influence(tricky, geom, backend=backend)
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(grad))
    assert np.all(phi > 0)  # a positive source density has a positive potential
    # Far away the panel is a point source of strength = area: phi -> A / r.
    far = np.array([[2.0, 1.0, 0.0]]) + 1e6 * np.array([[0.3, -0.4, np.sqrt(0.75)]])
    phi, grad = influence(far, geom, backend=backend)
    r = np.linalg.norm(far - [2.0, 1.0, 0.0])
    assert phi[0, 0] == pytest.approx(8.0 / r, rel=1e-9)
    expected = -8.0 * (far[0] - [2.0, 1.0, 0.0]) / r**3
    np.testing.assert_allclose(grad[0, 0], expected, rtol=1e-6)


def test_on_an_edge_the_logarithm_is_capped_not_infinite():
    rect = np.array([[0, 0, 0], [4.0, 0, 0], [4.0, 2.0, 0], [0, 2.0, 0]])
    phi, grad = influence(np.array([[2.0, 0.0, 0.0]]), geometry_of(rect))
    assert np.isfinite(phi).all() and np.isfinite(grad).all()
