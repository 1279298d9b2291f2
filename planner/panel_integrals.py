"""Closed-form potential and gradient of a uniform source panel.

For a planar convex polygon S with unit source density,

    phi'(x)      = ∫_S dS / R,            R = |x - y|
    grad phi'(x) = -∫_S (x - y) / R³ dS

In the panel frame (e1, e2 in the plane, n the outward normal, z = (x - o)·n)
Gauss's theorem in the plane turns the area integral into edge integrals
(Hess & Smith 1967; Newman 1986):

    phi'      = Σ_k d_k L_k - z Ω_n
    grad phi' = -Σ_k L_k m_k - Ω_n n

with, for edge k from vertex a to vertex b (length s_k, outward in-plane
normal m_k):

    d_k = (a - p)·m_k           signed distance of the projection p to the
                                 edge line, positive on the inner side,
    L_k = ln((r_a + r_b + s_k) / (r_a + r_b - s_k)) = ∫_edge dl / R,
    Ω_n = the solid angle of S seen from x, signed like z (→ ±2π on the panel).

The solid angle is also a sum over edges: with c = |z|, τ the position along
the edge line measured from the foot of the perpendicular from p, and R the
distance to the point at τ,

    Ω = Σ_k [F_k(τ_b) - F_k(τ_a)],   F_k(τ) = atan(τ d_k (τ² + d_k²) / ((R + c)(d_k² R + c τ²)))

(the in-plane angle the edge subtends minus its out-of-plane correction,
folded into one arctangent whose denominator never changes sign), and each
difference is taken as one atan2. It is exact to rounding near the panel,
where the Van Oosterom–Strackee triangle formula cancels (just above the
panel its denominator vanishes); far away the roles swap (the edge terms are
O(1) and cancel to Ω ~ A z / r³, while every term of the triangle formula is
positive). So points within `FAR_FACTOR` panel diameters of the centroid use
the edge form, farther ones the triangle fan, whose triple products
-z · (twice the triangle area) are exact because the areas are precomputed.

So just outside the panel on its normal side n·grad phi' → -2π (the self term).

Numerics. ``r_a + r_b - s_k`` is computed as the sum of
``r_a - t = h² / (r_a + t)`` and ``r_b - (s - t)`` (h the distance to the edge
line, t the position along it), which has no cancellation near the edge and its
extensions; L_k uses log1p, so far points lose nothing either. Ω_n is the
edge sum near the panel and the triangle fan far from it, as above. A point
exactly in the panel plane gets Ω_n = 0: the right value outside the polygon,
and the principal value (mean of the two one-sided limits) on the panel
itself. On an edge, where the gradient is genuinely (logarithmically)
singular, the logarithm is capped instead of returning inf.

Two interchangeable kernels evaluate these formulas: a compiled one (numba,
`planner._kernels_numba`) and a pure numpy one (`planner._kernels_numpy`) that
the tests compare against it and that runs wherever numba is missing. Both
read the panels' frames and edges from `planner.panel_geometry` (computed once
per panel set); this module chooses between them and is the one the rest of
the planner calls. For box faces (rectangles) `planner.field` uses the
compiled cell kernels directly (`planner._kernels_numba`, tested against these
and against cubature in tests/test_panel_cache.py).
"""

from __future__ import annotations

import os
from typing import Literal

import numpy as np

from planner import _kernels_numpy
from planner.panel_geometry import FAR_FACTOR, FloatArray, PanelGeometry

__all__ = ["FAR_FACTOR", "Backend", "PanelGeometry", "default_backend", "flow_velocity", "influence",
           "normal_derivative_matrix", "weighted_gradient", "weighted_potential"]

Backend = Literal["numba", "numpy"]

try:  # numba is a declared dependency; the numpy path keeps everything working without it.
    from planner import _kernels_numba
except ImportError:  # pragma: no cover - exercised only on machines without numba
    _kernels_numba = None  # type: ignore[assignment]


def default_backend() -> Backend:
    """The kernel used when none is asked for: numba unless unavailable or
    ``PANELNAV_KERNELS=numpy`` is set."""
    if _kernels_numba is None or os.environ.get("PANELNAV_KERNELS", "").lower() == "numpy":
        return "numpy"
    return "numba"


def _as_points(points: object) -> FloatArray:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim == 1:
        pts = pts.reshape(1, -1)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    return pts


def _kernels(backend: Backend | None):
    chosen = backend or default_backend()
    if chosen == "numba":
        if _kernels_numba is None:
            raise RuntimeError("the numba backend was asked for but numba is not installed")
        return _kernels_numba
    if chosen == "numpy":
        return _kernels_numpy
    raise ValueError(f"unknown kernel backend {backend!r}; expected 'numba' or 'numpy'")


def influence(
    points: object, geometry: PanelGeometry, backend: Backend | None = None
) -> tuple[FloatArray, FloatArray]:
    """phi'_j(x_i) and grad phi'_j(x_i) for every point and panel.

    Returns (phi, grad) with shapes (N, m) and (N, m, 3).
    """
    pts = _as_points(points)
    return _kernels(backend).influence(pts, geometry)


def weighted_potential(
    points: object, geometry: PanelGeometry, weights: FloatArray, backend: Backend | None = None
) -> FloatArray:
    """Σ_j w_j phi'_j(x_i), shape (N,), without storing the (N, m) matrix."""
    pts = _as_points(points)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    return _kernels(backend).weighted_potential(pts, w, geometry)


def weighted_gradient(
    points: object, geometry: PanelGeometry, weights: FloatArray, backend: Backend | None = None
) -> FloatArray:
    """Σ_j w_j grad phi'_j(x_i), shape (N, 3), without storing (N, m, 3)."""
    pts = _as_points(points)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    return _kernels(backend).weighted_gradient(pts, w, geometry)


def normal_derivative_matrix(
    geometry: PanelGeometry, centres: FloatArray, backend: Backend | None = None
) -> FloatArray:
    """P_ij = n_i · grad phi'_j(c_i), shape (m, m) (paper Eq. 14).

    The diagonal is the one-sided limit from outside, exactly -2π.
    """
    c = np.ascontiguousarray(centres, dtype=np.float64)
    return _kernels(backend).normal_derivative_matrix(c, geometry)


def flow_velocity(
    points: object,
    geometry: PanelGeometry,
    weights: FloatArray,
    uniform: FloatArray,
    goal: FloatArray,
    lambda_g: float,
    backend: Backend | None = None,
) -> FloatArray:
    """The whole flow in one pass: uniform - λ_g (x - x_g)/|x - x_g|³ - Σ_j w_j grad phi'_j(x).

    Shape (N, 3). Fused so a single-point query pays one call, not four.
    """
    pts = _as_points(points)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    uni = np.ascontiguousarray(uniform, dtype=np.float64)
    x_g = np.ascontiguousarray(goal, dtype=np.float64)
    return _kernels(backend).flow_velocity(pts, w, geometry, uni, x_g, float(lambda_g))
